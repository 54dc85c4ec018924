"""The docs use the real API: docs/tuning.md's Python examples run, and the calls written in the docs bind.

``test_tuning_examples_run`` runs every ```python block of docs/tuning.md in order, in one namespace (a later block
may use an earlier block's names, as the page says), in a temporary working directory that holds a small untrained
HRLPC model at ``hrlpc_runs/train/hrlpc_model.zip``, where the page loads it from. The page keeps realistic
budgets; before the blocks run, :data:`TINY_BUDGETS` replaces each one by a tiny one (plain string replacement;
also the trade-off's crash limit, which an untrained model cannot meet), and the test checks that every budget the
blocks set was replaced: a block with a budget that :data:`TINY_BUDGETS` does not know fails here until it is added.

``test_calls_in_the_docs_bind`` binds every inline call of a known function or class (```name(args)```, e.g. a
signature in a list) to its real signature with ``inspect.signature(f).bind`` (``bind_partial`` where the call
writes ``...``; ``name=`` with no value stands for any value); where a call names every parameter, their order and
the defaults it writes must be the real ones.
"""

import ast
import inspect
import pathlib
import re
import warnings

import pytest

import sb3_hrlpc.constraints
import sb3_hrlpc.pilots
import sb3_hrlpc.shared_control
import sb3_hrlpc.tuning
from sb3_hrlpc import HRLPC, SharedControlPolicy
from sb3_hrlpc.shared_control.config import CopilotConfig

DOCS = pathlib.Path(__file__).resolve().parents[1] / "docs"

#: The page's budget -> the test's (volunteer_population() -> its first 2 volunteers), and the crash limit.
TINY_BUDGETS = {
    "n_trials=50": "n_trials=2",
    "n_trials=60": "n_trials=2",
    "n_episodes=10": 'n_episodes=1, n_envs=2, env_kwargs={"max_episode_steps": 200}',
    "volunteer_population()": "volunteer_population()[:2]",
    "progress_bar=True": "progress_bar=False",
    # the untrained model crashes in every episode: no trial would meet the page's crash limit
    "max_crash_rate=0.1": "max_crash_rate=1.0",
}
#: The files each block of docs/tuning.md writes in the working directory.
EXPECTED_FILES = [
    ["tuning.db", "copilot_tuned.zip"],
    ["hrlpc_tuning.db", "hrlpc_copilot_tuned.zip"],
    ["pareto_front.png"],
]


def python_blocks(page: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", (DOCS / page).read_text(), flags=re.S | re.M)


def with_tiny_budgets(code: str) -> tuple[str, set[str]]:
    """``code`` with :data:`TINY_BUDGETS` applied, and the budgets it held."""
    used = {budget for budget in TINY_BUDGETS if budget in code}
    for budget, tiny in TINY_BUDGETS.items():
        code = code.replace(budget, tiny)
    trials = re.findall(r"n_trials=(\d+)", code)
    episodes = re.findall(r"n_episodes=(\d+)", code)
    assert set(trials) <= {"2"} and set(episodes) <= {"1"}, f"a budget TINY_BUDGETS does not replace:\n{code}"
    assert not re.search(r"volunteer_population\(\)(?!\[:2\])", code), f"all volunteers fly:\n{code}"
    return code, used


def test_tuning_examples_run(tmp_path, monkeypatch):
    import gymnasium as gym

    from sb3_hrlpc.constraints import graded_constraint_family

    blocks = python_blocks("tuning.md")
    assert len(blocks) == len(EXPECTED_FILES), "a block was added or removed: update EXPECTED_FILES"
    monkeypatch.chdir(tmp_path)
    tiny = HRLPC(
        "MlpPolicy",
        gym.make("sb3_hrlpc/LunarLanderTarget-v0"),
        graded_constraint_family(sb3_hrlpc.pilots.pilot_population()[:2]),
        policy_kwargs={"net_arch": [16]},
        buffer_size=1000,
        seed=0,
    )
    (tmp_path / "hrlpc_runs" / "train").mkdir(parents=True)
    tiny.save(tmp_path / "hrlpc_runs" / "train" / "hrlpc_model.zip")
    namespace: dict = {"__name__": "docs_tuning"}
    used: set[str] = set()
    for number, (block, files) in enumerate(zip(blocks, EXPECTED_FILES)):
        code, budgets = with_tiny_budgets(block)
        used |= budgets
        with warnings.catch_warnings():  # a tiny study is flat or within noise, and says so
            warnings.simplefilter("ignore", sb3_hrlpc.tuning.FlatStudyWarning)
            warnings.simplefilter("ignore", sb3_hrlpc.tuning.NoiseWarning)
            exec(compile(code, f"docs/tuning.md block {number}", "exec"), namespace)
        for name in files:
            assert (tmp_path / name).is_file(), f"block {number} wrote no {name}"
    assert used == set(TINY_BUDGETS), f"budgets no block sets any more: {set(TINY_BUDGETS) - used}"
    for name in ("copilot_tuned.zip", "hrlpc_copilot_tuned.zip"):
        assert isinstance(SharedControlPolicy.load(tmp_path / name), SharedControlPolicy)


def known_callables() -> dict[str, object]:
    """The package's public functions and classes by the names the docs write them with."""
    known: dict[str, object] = {}
    for module in (sb3_hrlpc.tuning, sb3_hrlpc.pilots, sb3_hrlpc.constraints, sb3_hrlpc.shared_control):
        for name in getattr(module, "__all__", dir(module)):
            value = getattr(module, name, None)
            if callable(value) and not name.startswith("_") and not inspect.ismodule(value):
                known[name] = value
    known.update(CopilotConfig=CopilotConfig, HRLPC=HRLPC, SharedControlPolicy=SharedControlPolicy)
    known.update({f"CopilotConfig.{name}": getattr(CopilotConfig, name) for name in ("from_file", "from_policy")})
    return {name: v for name, v in known.items() if not (inspect.isclass(v) and issubclass(v, BaseException))}


#: An inline call: `name(args)`, optionally followed by `-> what it returns`.
INLINE_CALL = re.compile(r"`([A-Za-z_][\w.]*)\(([^`]*?)\)(?:\s*->[^`]*)?`", flags=re.S)


def inline_calls(page: str) -> list[tuple[str, str]]:
    known = known_callables()
    return [(name, args) for name, args in INLINE_CALL.findall((DOCS / page).read_text()) if name in known]


@pytest.mark.parametrize("page", ["tuning.md", "alpha_beta.md", "pilots.md"])
def test_calls_in_the_docs_bind(page):
    known = known_callables()
    calls = inline_calls(page)
    assert calls, f"no inline call found in {page}"
    for name, args in calls:
        written = f"{name}({' '.join(args.split())})"
        call = ast.parse("f({})".format(re.sub(r"(\w+)=\s*(?=,|$)", r"\1=...", args)), mode="eval").body
        signature = inspect.signature(known[name])
        keywords = {k.arg: k.value for k in call.keywords if k.arg is not None}
        for unpacked in (k.value for k in call.keywords if k.arg is None):
            settings = getattr(sb3_hrlpc.shared_control, getattr(unpacked, "id", ""), None)
            if isinstance(settings, dict):  # **PAPER_ARBITRATION: its settings
                keywords.update(dict.fromkeys(settings, unpacked))
            else:  # **kwargs in a signature
                kinds = {p.kind for p in signature.parameters.values()}
                assert inspect.Parameter.VAR_KEYWORD in kinds, f"{page}: {written} takes no **kwargs: {signature}"
        elided = [a for a in call.args if isinstance(a, ast.Constant) and a.value is Ellipsis]
        args = [a for a in call.args if a not in elided]
        try:  # `...` stands for arguments left out: the rest must still bind
            (signature.bind_partial if elided else signature.bind)(*args, **keywords)
        except TypeError as error:
            pytest.fail(f"{page}: {written} does not bind to {name}{signature}: {error}")
        positional = [a.id for a in call.args if isinstance(a, ast.Name)]
        if len(positional) == len(call.args) and positional + list(keywords) == list(signature.parameters):
            for parameter, value in keywords.items():  # a full signature: its defaults are the real ones
                try:
                    default = ast.literal_eval(value)
                except ValueError:
                    continue
                real = signature.parameters[parameter].default
                assert default == real, f"{page}: {written} gives {parameter}={default!r}, the code {real!r}"
