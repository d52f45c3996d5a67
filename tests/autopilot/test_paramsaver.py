"""The parameter writer thread: writes applied at once, saved in batches,
atomically, everything pending saved at close, a failed save reported and
retried."""

from __future__ import annotations

import json
import os

from autopilot.config import PARAMS, CheckedParamStore
from autopilot.paramsaver import ParamSaver


def _stored(path) -> dict:
    return json.loads(path.read_text())["params"]


def test_a_burst_is_applied_at_once_and_saved_in_few_writes(tmp_path):
    path = tmp_path / "params.json"
    store = CheckedParamStore(PARAMS, path=path)
    with ParamSaver(store, interval_s=0.2) as saver:
        store.save_hook = saver.request
        for i in range(300):
            store.set("Q_RLL_P", 1.0 + (i % 10) * 0.1)
            assert store["Q_RLL_P"] == store.spec("Q_RLL_P").check(1.0 + (i % 10) * 0.1)  # in force now
        assert saver.flush(30.0)
        assert abs(_stored(path)["Q_RLL_P"] - 1.9) < 1e-6
        assert saver.stats.requests == 300 and 1 <= saver.stats.saves <= 30
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # no temporary file left


def test_close_saves_what_is_pending(tmp_path):
    path = tmp_path / "params.json"
    store = CheckedParamStore(PARAMS, path=path)
    saver = ParamSaver(store, interval_s=60.0).start()  # a long batching wait
    store.save_hook = saver.request
    store.set("Q_RLL_P", 1.5)
    store.set("Q_RLL_P", 1.6)
    saver.close()  # the exit: what is pending reaches the disk, no 60 s wait
    assert abs(_stored(path)["Q_RLL_P"] - 1.6) < 1e-6 and not saver.pending


def test_a_failed_save_is_reported_and_retried(tmp_path):
    folder = tmp_path / "gone"
    folder.mkdir()
    store = CheckedParamStore(PARAMS, path=folder / "params.json")
    warnings: list[str] = []
    with ParamSaver(store, interval_s=0.0, warn=warnings.append) as saver:
        store.save_hook = saver.request
        os.rmdir(folder)  # the folder vanishes: the save fails
        store.set("Q_RLL_P", 1.5)
        assert saver.flush(30.0)
        assert store.save_error and "cannot save parameters" in store.save_error
        assert store["Q_RLL_P"] == 1.5 and saver.stats.failures == 1
        assert any("kept in memory" in w for w in warnings)
        folder.mkdir()
        store.set("Q_RLL_P", 1.6)  # the next change retries and succeeds
        assert saver.flush(30.0)
        assert store.save_error is None and abs(_stored(folder / "params.json")["Q_RLL_P"] - 1.6) < 1e-6


def test_stale_temp_files_are_removed_at_start(tmp_path):
    path = tmp_path / "params.json"
    dead = tmp_path / "params.json.tmp999999999"
    dead.write_text("{")
    other = tmp_path / "other.json.tmp999999999"  # another file's: not ours to remove
    other.write_text("{")
    notes: list[str] = []
    saver = ParamSaver(CheckedParamStore(PARAMS, path=path), warn=notes.append)
    assert not dead.exists() and other.exists() and saver.stats.stale_temps_removed == 1
    assert notes and "killed mid-save" in notes[0]
