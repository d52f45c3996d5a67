"""qpsil montecarlo: limits, the campaign's flights, and campaigns flown on
Dask: a real ``dask scheduler`` with two ``dask worker`` processes on this
machine (free ports, started here) gives the same numbers as a LocalCluster
of one worker, also when one of the workers is killed mid-campaign (its
flights are re-run on the other and counted)."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kernel import gainsfile
from kernel.errors import ConfigError
from kernel.gains import Gains
from qpsil import montecarlo as mc
from qpsil.batchsil import Outcome
from qpsil.cli import main
from qpsil.cluster import Cluster, ClusterError, ClusterSpec
from qpsil.variations import Variation


def _gains(path: Path) -> Path:
    entries = [gainsfile.GainsEntry("quad", "roll", Gains(1.2, 0.1, 0.05)),
               gainsfile.GainsEntry("quad", "pitch", Gains(1.0, 0.08, 0.04)),
               gainsfile.GainsEntry("fw", "roll", Gains(0.8, 0.2, 0.05), airspeed_mps=18.0)]
    path.write_text(gainsfile.dumps(entries))
    return path


# -- limits, spec, tasks (no flying) ---------------------------------------------------------

def test_limits_parse_and_judge():
    lim = mc.PassLimits.parse(["overshoot=20,rise=0.5", "sse=0.01", "pass-rate=0.9"])
    assert (lim.overshoot_pct, lim.rise_time, lim.steady_state_error, lim.pass_rate) == (20, 0.5, 0.01, 0.9)
    assert math.isinf(lim.settling_time)
    good = Outcome("quad/roll", Variation(), True, "", 1.0,
                   {"overshoot_pct": 10.0, "rise_time": 0.3, "settling_time": math.inf, "steady_state_error": -0.005})
    bad = Outcome("quad/roll", Variation(), True, "", 1.0,
                  {"overshoot_pct": 25.0, "rise_time": 0.3, "settling_time": 1.0, "steady_state_error": 0.02})
    assert lim.failures(good) == [] and lim.margin(good) == pytest.approx(0.6)
    why = lim.failures(bad)
    assert len(why) == 2 and why[0].startswith("overshoot 25.0 %")
    assert lim.failures(Outcome("quad/roll", Variation(), False, "physics diverged: x", 9.0)) == ["physics diverged: x"]
    for text, match in (("overshoot", "NAME=VALUE"), ("speed=3", "NAME=VALUE"), ("rise=fast", "not a number"),
                        ("rise=-1", "rise_time"), ("pass-rate=2", "pass-rate")):
        with pytest.raises(ConfigError, match=match):
            mc.PassLimits.parse(text)


def test_campaign_flights_follow_the_file(tmp_path):
    gains = gainsfile.load(_gains(tmp_path / "g.toml"))
    spec = mc.CampaignSpec(runs=3, seed=5)
    assert [f.label for f in spec.flights(gains)] == ["quad/roll", "quad/pitch", "fw/roll"]
    assert [f.label for f in mc.CampaignSpec(runs=3, axes=("pitch",)).flights(gains)] == ["quad/pitch"]
    with pytest.raises(ConfigError, match="no gains for transition"):
        mc.CampaignSpec(runs=3, modes=("transition",)).flights(gains)
    work = mc.tasks(spec, gains)
    assert len(work) == 3 * 4
    assert work[0].variation.index == -1 and [t.variation.index for t in work[1:4]] == [0, 1, 2]
    assert work[1].variation == work[5].variation  # flight i is the same world in every mode/axis
    assert mc.tasks(spec, gains)[7].variation == work[7].variation
    assert work[0].params["Q_RLL_P"] == pytest.approx(1.2, rel=1e-7)
    for bad, match in (({"runs": 0}, "--runs"), ({"modes": ("hover",)}, "--modes"), ({"amplitude": 0.0}, "non-zero")):
        with pytest.raises(Exception, match=match):
            mc.CampaignSpec(**bad)


def test_cluster_spec_is_checked():
    for kw, match in (({"address": "udp://1.2.3.4:1"}, "tcp://HOST:PORT"), ({"workers": 0}, "--workers"),
                      ({"timeout_s": 0}, "timeout_s")):
        with pytest.raises(ConfigError, match=match):
            ClusterSpec(**kw)


def test_chunks_shrink_toward_the_end(monkeypatch):
    monkeypatch.setattr(Cluster, "n_workers", property(lambda self: 2))
    c = Cluster()
    for n in (1, 7, 66, 1000):
        sizes = c.chunk_sizes(n)
        assert sum(sizes) == n and max(sizes) <= 8 and sizes == sorted(sizes, reverse=True)
        assert sizes[-1] == 1
    assert c.chunk_sizes(66)[:2] == [8, 8]


def test_no_scheduler_is_one_line(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ClusterError, match="no dask scheduler answered"):
        Cluster(ClusterSpec(address=f"tcp://127.0.0.1:{port}", connect_timeout_s=2)).start()


# -- a real scheduler and two real workers ---------------------------------------------------

class DaskCluster:
    """``dask scheduler`` and ``dask worker`` processes (free ports, no nanny: a killed worker stays dead)."""

    def __init__(self, folder: Path, n_workers: int = 2) -> None:
        self.folder = folder
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        sfile = folder / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.scheduler = self._start(["scheduler", "--host", "127.0.0.1", "--port", "0",
                                      "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sfile)],
                                     "scheduler", env)
        deadline = time.monotonic() + 60
        while not sfile.exists() or not sfile.read_text().strip():
            if time.monotonic() > deadline or self.scheduler.poll() is not None:
                raise RuntimeError(f"the scheduler did not start: {(folder / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.2)
        self.address = json.loads(sfile.read_text())["address"]
        self.workers = [self._start(["worker", self.address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
                                     "--dashboard-address", "127.0.0.1:0", "--name", f"w{i}"], f"worker{i}", env)
                        for i in range(n_workers)]

    def _start(self, args: list[str], name: str, env: dict) -> subprocess.Popen:
        log = open(self.folder / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log, stderr=subprocess.STDOUT, env=env,
                             cwd=self.folder, start_new_session=True)
        self.procs.append(p)
        return p

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def dask_cluster(tmp_path):
    c = DaskCluster(tmp_path)
    try:
        yield c
    finally:
        c.close()


def _numbers(path: Path) -> dict:
    data = json.loads(path.read_text())
    data.pop("run")
    return data


@pytest.mark.sil
def test_scheduler_with_two_workers_gives_the_local_numbers(tmp_path, dask_cluster, capsys):
    gains = _gains(tmp_path / "g.toml")
    common = [str(gains), "--runs", "5", "--seed", "3", "--modes", "quad,fw", "--no-figures", "--quiet"]
    main(["montecarlo", *common, "--cluster", dask_cluster.address, "--workers", "2", "--out", str(tmp_path / "tcp")])
    tcp_out = capsys.readouterr().out
    assert "on 2 worker(s)" in tcp_out and "0 flight(s) retried" in tcp_out
    main(["montecarlo", *common, "--cluster", "local", "--workers", "1", "--out", str(tmp_path / "local")])
    local_out = capsys.readouterr().out
    assert "on 1 worker(s)" in local_out
    a, b = _numbers(tmp_path / "tcp" / "montecarlo.json"), _numbers(tmp_path / "local" / "montecarlo.json")
    assert a == b
    assert [x["mode"] + "/" + x["axis"] for x in a["axes"]] == ["quad/roll", "quad/pitch", "fw/roll"]
    run = json.loads((tmp_path / "tcp" / "montecarlo.json").read_text())["run"]
    assert run["flights"] == 18 and run["workers"] == 2


def test_workers_are_quiet_on_a_scheduler_and_locally(dask_cluster):
    """Dask's 10 ms profiler and 20 ms tick cost CPU the flights need: stopped
    and slowed on the workers of a running scheduler (started with dask's
    defaults, as the fixture does) and on a LocalCluster's."""
    from distributed import Client

    def _housekeeping(dask_worker) -> dict:  # nested: pickled by value, the workers cannot import tests/
        pcs = dask_worker.periodic_callbacks
        return {"profile": "profile" in pcs and pcs["profile"].is_running(), "tick_ms": pcs["tick"].callback_time}

    on_scheduler = Cluster(ClusterSpec(address=dask_cluster.address, workers=2))

    with Client(dask_cluster.address) as plain:
        plain.wait_for_workers(2, timeout=60)
        assert all(v["profile"] and v["tick_ms"] == 20 for v in plain.run(_housekeeping).values())
    with on_scheduler as c:
        states = c.client.run(_housekeeping)
    assert len(states) == 2 and all(not v["profile"] and v["tick_ms"] == 1000 for v in states.values()), states
    with Cluster(ClusterSpec(workers=1)) as c:
        states = c.client.run(_housekeeping)
    assert len(states) == 1 and all(not v["profile"] and v["tick_ms"] == 1000 for v in states.values()), states


@pytest.mark.sil
def test_a_killed_worker_has_its_flights_rerun(tmp_path, dask_cluster):
    gains = gainsfile.load(_gains(tmp_path / "g.toml"))
    spec = mc.CampaignSpec(runs=9, seed=4, modes=("quad",))
    with Cluster(ClusterSpec(address="local", workers=1)) as c:
        reference = mc.run_campaign(gains, spec, c)
    killed = []

    def progress(done: int, total: int) -> None:
        if not killed and done >= 4:
            victim = dask_cluster.workers[0]
            victim.kill()  # SIGKILL: no goodbye to the scheduler, its running flights are lost
            victim.wait()
            killed.append(done)

    with Cluster(ClusterSpec(address=dask_cluster.address, workers=2)) as c:
        result = mc.run_campaign(gains, spec, c, progress=progress)
    assert killed, "the campaign ended before a worker could be killed"
    assert result.run["retried"] >= 1
    assert result.run["workers"] == 1  # the survivor
    assert result.results_json() == reference.results_json()


@pytest.mark.sil
def test_cli_fails_its_limits_with_status_1_and_draws_figures(tmp_path, capsys):
    gains = _gains(tmp_path / "g.toml")
    code = main(["montecarlo", str(gains), "--runs", "2", "--modes", "quad", "--axes", "roll", "--limit", "rise=0.01",
                 "--workers", "1", "--out", str(tmp_path / "mc"), "--quiet"])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAIL" in out and re.search(r"rise \d+\.\d+ s > 0\.01|never reached 90 %", out) and "FAILS its limits" in out
    assert (tmp_path / "mc" / "figures" / "montecarlo-quad-roll.png").stat().st_size > 10_000
    data = json.loads((tmp_path / "mc" / "montecarlo.json").read_text())
    assert data["limits"]["rise_time"] == 0.01 and not data["passed"]
    assert data["axes"][0]["worst"]["describe"].startswith("wind ")


@pytest.mark.parametrize("extra,words", [
    (["--cluster", "udp://127.0.0.1:1"], "tcp://HOST:PORT"),
    (["--vary", "wind_mps=50"], "wind_mps"),
    (["--vary", "gusts=1"], "unknown variation limit 'gusts'"),
    (["--limit", "overshoot=-1"], "overshoot_pct"),
    (["--runs", "0"], "--runs"),
])
def test_cli_bad_input_is_one_line(tmp_path, capsys, extra, words):
    gains = _gains(tmp_path / "g.toml")
    assert main(["montecarlo", str(gains), "--out", str(tmp_path / "mc"), *extra]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1, err
