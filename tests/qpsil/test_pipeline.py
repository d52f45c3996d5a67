import pytest

from qpsil.pipeline import Pipeline, Stage, StageFailed


def _stage(tmp_path, name, calls, setting, fail=False, inputs=()):
    out = tmp_path / f"{name}.txt"

    def run():
        calls.append(name)
        if fail:
            raise RuntimeError("boom")
        out.write_text(f"{name}:{setting}")
        return f"{name} done", {"n": len(calls)}

    return Stage(name, lambda: ({"s": setting}, list(inputs)), run, lambda: [out])


def test_skips_unchanged_and_reruns_changed(tmp_path):
    calls = []
    p = Pipeline(tmp_path)
    a = p.run(_stage(tmp_path, "a", calls, 1))
    p.run(_stage(tmp_path, "b", calls, 1, inputs=[tmp_path / "a.txt"]))
    assert calls == ["a", "b"] and not a.skipped
    p2 = Pipeline(tmp_path)
    assert p2.run(_stage(tmp_path, "a", calls, 1)).skipped
    assert p2.run(_stage(tmp_path, "b", calls, 1, inputs=[tmp_path / "a.txt"])).skipped
    assert calls == ["a", "b"]
    # a changed setting reruns a; b's input file changed, so b reruns too
    p3 = Pipeline(tmp_path)
    p3.run(_stage(tmp_path, "a", calls, 2))
    p3.run(_stage(tmp_path, "b", calls, 1, inputs=[tmp_path / "a.txt"]))
    assert calls == ["a", "b", "a", "b"]


def test_force_and_missing_output(tmp_path):
    calls = []
    Pipeline(tmp_path).run(_stage(tmp_path, "a", calls, 1))
    Pipeline(tmp_path, force=["a"]).run(_stage(tmp_path, "a", calls, 1))
    (tmp_path / "a.txt").unlink()
    Pipeline(tmp_path).run(_stage(tmp_path, "a", calls, 1))
    assert calls == ["a", "a", "a"]


def test_failure_names_stage_and_keeps_earlier(tmp_path):
    calls = []
    p = Pipeline(tmp_path)
    p.run(_stage(tmp_path, "a", calls, 1))
    with pytest.raises(StageFailed, match=r"stage b failed: boom \(kept: a; rerun to resume\)"):
        p.run(_stage(tmp_path, "b", calls, 1, fail=True))
    assert Pipeline(tmp_path).run(_stage(tmp_path, "a", calls, 1)).skipped
