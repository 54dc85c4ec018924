"""Loading a saved model: a missing, truncated, damaged or foreign file is a ValueError that says what is wrong
and what to do, for HRLPC and MaskableQRDQN; the good file beside it still loads."""

import re
import zipfile

import numpy as np
import pytest
from sb3_contrib import QRDQN

from sb3_hrlpc import HRLPC, MaskableQRDQN
from sb3_hrlpc.cli import main
from sb3_hrlpc.common.loading import class_path, import_class
from sb3_hrlpc.constraints.base import Unconstrained
from sb3_hrlpc.qrdqn_mask.qrdqn_mask import MaskableReplayBuffer

SMALL = dict(policy_kwargs=dict(net_arch=[8]), buffer_size=100, seed=0, device="cpu")


def make(cls):
    if cls is HRLPC:
        return HRLPC("MlpPolicy", "CartPole-v1", [Unconstrained(2)], compile_loss=False, **SMALL)
    return MaskableQRDQN("MlpPolicy", "CartPole-v1", constraint=Unconstrained(2), **SMALL)


def truncated(raw, tmp_path):
    (tmp_path / "bad.zip").write_bytes(raw[: len(raw) // 2])


def flipped_byte(raw, tmp_path):
    with zipfile.ZipFile(tmp_path / "good.zip") as archive:  # flip a byte inside the stored 'data' part
        info = archive.getinfo("data")
    damaged = bytearray(raw)
    damaged[info.header_offset + 30 + len(info.filename) + info.compress_size // 2] ^= 0xFF
    (tmp_path / "bad.zip").write_bytes(bytes(damaged))


def unreadable_networks(raw, tmp_path):
    with zipfile.ZipFile(tmp_path / "good.zip") as good, zipfile.ZipFile(tmp_path / "bad.zip", "w") as bad:
        for name in good.namelist():
            data = good.read(name)
            bad.writestr(name, data[:50] if name == "policy.pth" else data)  # a valid zip, a broken torch file


def not_a_zip(raw, tmp_path):
    (tmp_path / "bad.zip").write_bytes(b"this is not a model")


def garbage_networks(raw, tmp_path):
    with zipfile.ZipFile(tmp_path / "good.zip") as good, zipfile.ZipFile(tmp_path / "bad.zip", "w") as bad:
        for name in good.namelist():
            bad.writestr(name, b"\x80\x04garbage" * 64 if name == "policy.pth" else good.read(name))


def no_networks(raw, tmp_path):
    with zipfile.ZipFile(tmp_path / "good.zip") as good, zipfile.ZipFile(tmp_path / "bad.zip", "w") as bad:
        for name in good.namelist():
            if name != "policy.pth":
                bad.writestr(name, good.read(name))


DAMAGE = {
    truncated: "(not a readable model file|not a complete SB3 model file).*truncated",
    flipped_byte: "damaged: its part 'data' fails the CRC check",
    unreadable_networks: "damaged: torch cannot read its part 'policy.pth'",
    not_a_zip: "not a readable model file",
    no_networks: "not a complete SB3 model file: it lacks policy.pth \\(a truncated file",
    # torch's own advice (load it with weights_only=False) would run code from a damaged file: not passed on
    garbage_networks: "damaged: torch cannot read its part 'policy.pth' \\(not a network file torch can read "
    "without running code from it\\)",
}


@pytest.mark.parametrize("cls", [HRLPC, MaskableQRDQN])
@pytest.mark.parametrize("damage", DAMAGE, ids=lambda f: f.__name__)
def test_a_damaged_file_is_a_clear_error_and_the_good_file_still_loads(cls, damage, tmp_path):
    model = make(cls)
    model.save(tmp_path / "good.zip")
    damage((tmp_path / "good.zip").read_bytes(), tmp_path)
    with pytest.raises(ValueError, match=DAMAGE[damage]) as error:
        cls.load(tmp_path / "bad.zip")
    assert "Save the model again" in str(error.value)
    obs = np.zeros((3, 4), dtype=np.float32)
    loaded = cls.load(tmp_path / "good")  # SB3's convention: the .zip suffix may be left out
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize(
    "cls, saved_by, names",
    [
        (HRLPC, QRDQN, "constraints, members, scheduler"),
        (HRLPC, MaskableQRDQN, "constraints, members, scheduler"),
        (MaskableQRDQN, QRDQN, "_uses_constraint"),
        (MaskableQRDQN, HRLPC, "_uses_constraint"),
    ],
)
def test_a_model_of_another_algorithm_is_refused_with_the_class_to_use(cls, saved_by, names, tmp_path):
    other = QRDQN("MlpPolicy", "CartPole-v1", **SMALL) if saved_by is QRDQN else make(saved_by)
    other.save(tmp_path / "other.zip")
    with pytest.raises(ValueError, match=f"another algorithm, not {cls.__name__}: its saved settings lack {names}"):
        cls.load(tmp_path / "other.zip")


def test_a_copilot_file_is_refused_with_the_class_that_loads_it(tmp_path):
    from sb3_hrlpc import SharedControlPolicy
    from sb3_hrlpc.envs import LunarLanderTarget

    model = HRLPC("MlpPolicy", LunarLanderTarget(), [Unconstrained(4)], compile_loss=False, n_quantiles=5,
                  policy_kwargs=dict(net_arch=[16]))  # fmt: skip
    path = SharedControlPolicy(model, alpha=0.5, beta=0.5).save(tmp_path / "copilot.zip")
    with pytest.raises(ValueError, match="is a copilot file .* load it with SharedControlPolicy.load\\(path\\)"):
        HRLPC.load(path)
    assert SharedControlPolicy.load(path).alpha == 0.5


def test_a_missing_file_names_both_paths_tried(tmp_path):
    with pytest.raises(FileNotFoundError, match="No model file at .*nothing'.*nothing.zip"):
        HRLPC.load(tmp_path / "nothing")


def test_the_command_line_reports_a_damaged_model_without_a_traceback(tmp_path, capsys):
    (tmp_path / "model.zip").write_bytes(b"junk")
    assert main(["evaluate", "--model", str(tmp_path / "model.zip"), "--episodes", "1"]) == 2  # main returns the code
    err = capsys.readouterr().err
    assert re.search("--model .*model.zip.*not a readable model file", err) and "Traceback" not in err


def test_a_class_path_finds_the_class_again():
    for cls in (HRLPC, MaskableQRDQN, MaskableReplayBuffer):
        assert import_class(class_path(cls)) is cls
    assert import_class(class_path(HRLPC), base=HRLPC) is HRLPC


@pytest.mark.parametrize(
    ("path", "message"),
    [
        ("HRLPC", "looks like 'package.module:ClassName'"),
        ("sb3_hrlpc.nowhere:HRLPC", "Cannot find the class"),
        ("sb3_hrlpc:NoSuchClass", "Cannot find the class"),
        ("sb3_hrlpc.hrlpc.hrlpc:logger", "not a class"),
        ("sb3_hrlpc:MaskableQRDQN", "not a HRLPC class"),
    ],
)
def test_a_bad_class_path_is_a_clear_error(path, message):
    with pytest.raises(ValueError, match=message):
        import_class(path, base=HRLPC if "Maskable" in path else None)


def test_a_model_whose_rules_module_cannot_be_imported_says_which_and_what_to_do(tmp_path, monkeypatch):
    import sys

    from sb3_hrlpc.constraints.base import RuleConstraint
    from sb3_hrlpc.envs import LunarLanderTarget

    (tmp_path / "my_rules_for_the_test.py").write_text(
        "import numpy as np\n\n\ndef no_main(o):\n    m = np.ones((len(o), 4), dtype=bool)\n    m[:, 2] = False\n"
        "    return m\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_rules_for_the_test

    rule = RuleConstraint(my_rules_for_the_test.no_main, "no_main")
    model = HRLPC("MlpPolicy", LunarLanderTarget(), [Unconstrained(4), rule], compile_loss=False, n_quantiles=5,
                  policy_kwargs=dict(net_arch=[16]))  # fmt: skip
    model.save(tmp_path / "model")
    monkeypatch.undo()  # the module's folder leaves sys.path
    del sys.modules["my_rules_for_the_test"]
    with pytest.raises(ValueError, match="module 'my_rules_for_the_test', which cannot be imported here"):
        HRLPC.load(tmp_path / "model.zip")


def test_a_model_saved_without_its_constraints_says_so_not_another_algorithm(tmp_path):
    make(HRLPC).save(tmp_path / "model", exclude=["constraints"])
    with pytest.raises(ValueError, match="this HRLPC model was saved without constraints"):
        HRLPC.load(tmp_path / "model.zip")
