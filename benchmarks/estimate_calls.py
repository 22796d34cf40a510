"""How close ``eval --dry-run``'s call estimate (from the routes' stations) comes to the calls a run made.

For a run folder (finished, or interrupted: its finished episodes count), the estimate for exactly the
episodes it finished, under the run's recorded configuration, against the calls they made
(``results.parquet``, else the episode files). The issue asks for a ratio within [1/2, 2].

    python benchmarks/estimate_calls.py RUN

Last line: RESULT episodes=<n> estimated_calls=<n> run_calls=<n> ratio=<f>
"""

from __future__ import annotations

import argparse
from pathlib import Path

from msgnav_replay.config import config_from_dict
from msgnav_replay.dataset import Dataset
from msgnav_replay.eval import EpisodeRecord, RunFolder
from msgnav_replay.replay._estimate import estimate_run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    args = parser.parse_args()
    folder = RunFolder(args.run)
    manifest = folder.read_manifest()
    config = config_from_dict(manifest["config"])
    records = [
        EpisodeRecord.model_validate_json(path.read_text())
        for path in sorted((args.run / "episodes").glob("*.json"))
    ]
    finished = {record.episode_id for record in records if record.error is None}
    run_calls = sum(
        r.vlm_calls for record in records if record.episode_id in finished for r in record.results
    )
    dataset = Dataset(manifest["dataset_path"])
    episodes = [e for e in dataset.episodes if e.episode_id in finished]
    estimate = estimate_run(dataset, episodes, config, concurrency=1, rpm=None)
    for line in estimate.table():
        print(line)
    ratio = estimate.calls / max(run_calls, 1)
    figures = f"episodes={len(episodes)} estimated_calls={estimate.calls:.0f} run_calls={run_calls}"
    print(f"RESULT {figures} ratio={ratio:.3f}")


if __name__ == "__main__":
    main()
