"""Every test runs with its reply cache outside the user's own: $MSGNAV_CACHE_DIR points at a temporary
folder for the whole session (child processes inherit it), so a test that names no --cache-dir never
reads or writes the per-user cache folder. Each test starts with no unrecoverable VLM failures counted.
``replays`` lists the episodes a test's runs replayed (rather than read back)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def session_cache_dir(tmp_path_factory):
    with pytest.MonkeyPatch.context() as patch:
        directory = tmp_path_factory.mktemp("msgnav-cache")
        patch.setenv("MSGNAV_CACHE_DIR", str(directory))
        yield directory


@pytest.fixture(autouse=True)
def no_unrecoverable_failures_counted():
    from msgnav_replay.vlm import DEFAULT_STOP_AFTER, UNRECOVERABLE_STREAK, stop_after_unrecoverable

    UNRECOVERABLE_STREAK.reset()
    stop_after_unrecoverable(DEFAULT_STOP_AFTER)


@pytest.fixture
def replays(monkeypatch) -> list[str]:
    """The episodes replayed (not read back from an episode memo or from epoch 0) by the runs of a test,
    in the order they started."""
    from msgnav_replay.replay import _workers

    replayed: list[str] = []
    replay_run = _workers.EpisodeReplay.run

    def counted(self, **kwargs):
        replayed.append(self.episode.episode_id)
        return replay_run(self, **kwargs)

    monkeypatch.setattr(_workers.EpisodeReplay, "run", counted)
    return replayed
