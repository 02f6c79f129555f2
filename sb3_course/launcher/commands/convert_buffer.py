"""
``sb3-course convert-buffer``: a replay buffer pickled by SB3 (``model.save_replay_buffer``), turned once into a local
Minari dataset (:func:`sb3_course.offline.convert.convert_buffer`).
"""

import argparse

from sb3_course.launcher.zoo import register_with_zoo

HELP = "turn a replay buffer .pkl you trust into a Minari dataset (un-pickles it)"


def run(prog: str, argv: list[str]) -> None:
    """
    Turn a replay buffer saved by SB3 (.pkl) into a local Minari dataset, once. This UN-PICKLES the file, which runs
    whatever it holds: only for a buffer you trust. The dataset is then read (and shared) without running anything.
    """
    parser = argparse.ArgumentParser(prog=prog, description=run.__doc__)
    parser.add_argument("buffer", help="the .pkl file of model.save_replay_buffer (un-pickled: only one you trust)")
    parser.add_argument("--dataset-id", required=True, help="Minari dataset id to create, namespace/name-vN")
    parser.add_argument("--env", help="environment ID it was collected in (kept in the dataset's metadata)")
    args = parser.parse_args(argv)
    register_with_zoo()
    from sb3_course.offline.convert import convert_buffer

    try:
        dataset = convert_buffer(args.buffer, args.dataset_id, args.env)
    except ValueError as error:
        parser.error(str(error))
    print(f"Converted {dataset.total_steps} transitions ({dataset.total_episodes} episodes) into {args.dataset_id!r}")
