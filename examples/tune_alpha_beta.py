"""Tune the copilot's arbitration thresholds alpha and beta with Optuna, and save the tuned copilot.

alpha is the tolerance for suboptimal human actions, beta the tolerance for dangerous ones (the paper's
``Omega_alpha`` and ``Omega_beta``). Each trial flies the same seeded shared-control episodes with simulated
volunteers and scores ``mean win rate - crash_weight * mean crash rate`` (TPE sampler, median pruner). The copilot
tuned is the shipped one, or ``--copilot FILE`` (a file of ``SharedControlPolicy.save``); its model, member, decoder,
floor, cost budget and trust are kept. The first trial is the baseline, at the copilot's own alpha and beta: when the
best trial is not distinguishably better (the episodes are too few to tell), the copilot keeps its own. Example, with
the study in a SQLite file::

    python examples/tune_alpha_beta.py --trials 30 --episodes 5 --storage tuning.db --out copilot_tuned.zip

Many workers, on one machine or many, share one study through a database server: start the same command in each,
with the same study name and a PostgreSQL URL (``pip install "sb3_hrlpc[postgres]"``)::

    python examples/tune_alpha_beta.py --trials 10 --storage postgresql+psycopg2://user:password@host:5432/hrlpc

Every worker adds its trials to the one study; a worker that dies mid-trial has its trial failed and retried.
A path ending in ``.log`` is an Optuna journal file instead, safe for several processes without a server.
"""

from __future__ import annotations

import argparse

import torch as th

from sb3_hrlpc import SharedControlPolicy
from sb3_hrlpc.pilots import volunteer_population
from sb3_hrlpc.tuning import (
    StudySettings,
    TrialSettings,
    all_trials_score_the_same,
    best_trial,
    compare_with_baseline,
    tune_copilot,
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copilot", default=None, help="a saved copilot file (default: the shipped copilot)")
    parser.add_argument("--trials", type=int, default=30, help="trials this worker runs")
    parser.add_argument("--episodes", type=int, default=5, help="shared-control episodes per volunteer and trial")
    parser.add_argument("--volunteers", type=int, default=12, help="the first N of the 12 simulated volunteers")
    parser.add_argument("--max-steps", type=int, default=1000, help="episode time limit (smaller: quicker trials)")
    parser.add_argument("--storage", default="tuning.db", help="SQLite file, .log journal or database URL")
    parser.add_argument("--study-name", default="hrlpc_alpha_beta", help="the study's name in the storage")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first evaluation episode")
    parser.add_argument("--sampler-seed", type=int, default=None, help="give each worker its own")
    parser.add_argument("--out", default="copilot_tuned.zip", help="where to save the tuned copilot")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    copilot = SharedControlPolicy.pretrained() if args.copilot is None else SharedControlPolicy.load(args.copilot)
    study, tuned = tune_copilot(
        copilot,
        volunteer_population()[: args.volunteers],
        n_trials=args.trials,
        trials=TrialSettings(
            n_episodes=args.episodes, seed=args.seed, env_kwargs={"max_episode_steps": args.max_steps}
        ),
        study=StudySettings(name=args.study_name, storage=args.storage, sampler_seed=args.sampler_seed),
    )
    best = best_trial(study)  # score ties go to the higher fidelity
    print(
        f"{len(study.trials)} trials in study {args.study_name!r} ({args.storage}); best trial {best.number}: "
        f"alpha {best.params['alpha']:.3f}, beta {best.params['beta']:.3f}, score {best.value:.3f} "
        f"(win {best.user_attrs['win_rate']:.3f}, crash {best.user_attrs['crash_rate']:.3f}, "
        f"fidelity {best.user_attrs['fidelity']:.3f})"
    )
    comparison = compare_with_baseline(study)  # the best against the baseline trial, the copilot's own setting
    if all_trials_score_the_same(study):
        print("every trial scored the same: nothing was learnt, the copilot keeps its own alpha and beta")
    elif comparison is not None and not comparison.distinguishable:
        print(comparison.message() if not comparison.best_is_baseline else "no trial beat the copilot's own setting")
        print("the copilot keeps its own alpha and beta")
    tuned.save(args.out)
    print(f"tuned copilot (alpha {tuned.alpha:.3f}, beta {tuned.beta:.3f}) saved to {args.out}")


if __name__ == "__main__":
    main()
