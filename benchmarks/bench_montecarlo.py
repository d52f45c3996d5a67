"""Monte Carlo throughput on Dask: the same campaign on 1 and 2 workers.

Flies one campaign (every mode/axis of a gains file with the autopilot's
current gains, ``--runs`` varied flights each plus the nominal) on

* a LocalCluster of 1 worker and of 2 workers (``--cluster local
  --workers N``), and
* a real ``dask scheduler`` with two ``dask worker`` processes started
  here (free ports), as docs/scale.md runs a cluster,

in rounds that take the clusters in turn, each round starting with the
next one (all started and warm first; an idle one costs little: its
workers run with qpsil's dask settings, qpsil.cluster.QUIET_CONFIG, 1.4 %
of a core for a scheduler and two workers), so a change of the shared
machine's load falls on each; checks that all give the same numbers, and
prints flights per second, the speed-up of 2 workers over 1 (best round
to best round and the median of the rounds' ratios; the target: at least
1.6x on a 2-core machine) and what a 10,000-flight campaign costs on 1 and 2 workers here,
projected for more (linear in the workers, from the per-worker rate of the
2-worker run). Cluster start-up (worker processes, JSBSim loads) is timed
apart. The machine is shared: the load average is printed, and so are the
CPU seconds a flight costs inside its worker and how many cores the
workers got (flight CPU seconds per wall second), which say whether 2
workers found 2 cores free.

Run by hand: ``.venv/bin/python benchmarks/bench_montecarlo.py [--runs N] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from kernel import gainsfile  # noqa: E402
from qpsil.cluster import Cluster, ClusterSpec, quiet_environ  # noqa: E402
from qpsil.montecarlo import CampaignSpec, run_campaign  # noqa: E402
from tuner.tuning import current_gains  # noqa: E402

TARGET_SPEEDUP = 1.6


def _gains() -> gainsfile.GainsFile:
    entries = [gainsfile.GainsEntry(m, a, current_gains(m, a)[0]) for m in ("quad", "transition", "fw")
               for a in ("roll", "pitch")]
    return gainsfile.GainsFile(None, tuple(entries), {}, {})


def campaign(c: Cluster, runs: int, seed: int) -> dict:
    res = run_campaign(_gains(), CampaignSpec(runs=runs, seed=seed), c)
    return {**res.run, "numbers": json.dumps(res.results_json(), sort_keys=True)}


def start_dask(folder: Path, workers: int) -> tuple[str, list[subprocess.Popen]]:
    procs = []
    sfile = folder / "scheduler.json"

    def start(args: list[str], name: str) -> subprocess.Popen:
        # as docs/scale.md starts them: dask's housekeeping set for flights (qpsil.cluster.QUIET_CONFIG)
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=open(folder / f"{name}.log", "w"),
                             stderr=subprocess.STDOUT, cwd=folder, start_new_session=True,
                             env={**os.environ, **quiet_environ()})
        procs.append(p)
        return p

    start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
           "--scheduler-file", str(sfile)], "scheduler")
    deadline = time.monotonic() + 60
    while not (sfile.exists() and sfile.read_text().strip()):
        if time.monotonic() > deadline:
            raise SystemExit("the dask scheduler did not start")
        time.sleep(0.2)
    address = json.loads(sfile.read_text())["address"]
    for i in range(workers):
        start(["worker", address, "--nthreads", "1", "--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0",
               "--name", f"w{i}"], f"worker{i}")
    return address, procs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=15, help="varied flights per mode/axis and round (default 15: 96 flights)")
    p.add_argument("--rounds", type=int, default=5,
                   help="rounds, each flown on every cluster in turn (default 5: the shared machine's per-core "
                        "speed moves +-20 %% between rounds)")
    args = p.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory() as tmp:
        address, procs = start_dask(Path(tmp), 2)
        clusters = {}
        try:
            for name, spec in (("local, 1 worker", ClusterSpec(workers=1)), ("local, 2 workers", ClusterSpec(workers=2)),
                               ("dask scheduler + 2 dask workers", ClusterSpec(address=address, workers=2))):
                t0 = time.perf_counter()
                c = clusters[name] = Cluster(spec)
                c.start()
                # every worker loads JSBSim and trims once, outside the timing
                run_campaign(_gains(), CampaignSpec(runs=max(1, c.n_workers - 1), seed=999, modes=("quad",),
                                                    axes=("roll",)), c)
                print(f"  {name}: up and warm in {time.perf_counter() - t0:.1f} s", flush=True)
            # rounds alternate the clusters, so a change of the machine's load falls on all of them
            rows: dict[str, list[dict]] = {name: [] for name in clusters}
            names = list(clusters)
            for r in range(args.rounds):
                # each round starts with another cluster: none always follows the same one
                for name in names[r % len(names):] + names[:r % len(names)]:
                    rows[name].append(campaign(clusters[name], args.runs, r))
                loads = " ".join(f"{x:.2f}" for x in os.getloadavg())
                print(f"  round {r + 1}: " + ", ".join(f"{n.split(',')[0] if 'scheduler' in n else n} "
                                                        f"{rows[n][-1]['flights_per_s']:.2f}/s" for n in clusters)
                      + f" (load {loads})", flush=True)
        finally:
            for c in clusters.values():
                c.close()
            for proc in procs:
                proc.send_signal(signal.SIGTERM)
            for proc in procs:
                proc.wait(timeout=30)
    first = next(iter(rows.values()))
    n, sim = first[0]["flights"], sum(x["sim_s"] for x in first) / len(first)
    same = all(len({rows[name][r]["numbers"] for name in rows}) == 1 for r in range(args.rounds))
    print(f"\ncampaign per round: 6 mode/axes x ({args.runs} varied + 1 nominal) = {n} flights, "
          f"{sim:.0f} s simulated; {args.rounds} rounds")
    print(f"  {'cluster':<34}{'best flights/s':>15}{'median':>9}{'RTF best':>10}{'CPU ms/flight':>14}"
          f"{'cores busy':>11}{'retried':>8}")
    best = {}
    for name, rs in rows.items():
        rates = sorted(x["flights_per_s"] for x in rs)
        best[name] = rates[-1]
        cpu = sum(x["flight_cpu_s"] for x in rs)
        busy = cpu / sum(x["wall_s"] for x in rs)  # CPU seconds in flights per wall second: cores we got
        print(f"  {name:<34}{rates[-1]:>15.2f}{rates[len(rates) // 2]:>9.2f}{rates[-1] * sim / n:>10.0f}"
              f"{1000 * cpu / (n * len(rs)):>14.0f}{busy:>11.2f}{sum(x['retried'] for x in rs):>8}")
    print(f"same numbers on every cluster, every round: {'yes' if same else 'NO'}")
    one = best["local, 1 worker"]
    for name in ("local, 2 workers", "dask scheduler + 2 dask workers"):
        ratio = [rows[name][r]["flights_per_s"] / rows["local, 1 worker"][r]["flights_per_s"] for r in range(args.rounds)]
        s2 = best[name] / one
        med = sorted(ratio)[len(ratio) // 2]
        print(f"speed-up of 2 workers over 1 ({name}): {s2:.2f}x best to best, median of the rounds' ratios "
              f"{med:.2f}x, per round {', '.join(f'{x:.2f}' for x in ratio)} (target {TARGET_SPEEDUP}x: "
              f"{'met' if min(s2, med) >= TARGET_SPEEDUP else 'not met'} on both)")
    two = best["local, 2 workers"]
    per_worker = two / 2
    print(f"\na 10,000-flight campaign (these flights: mean {sim / n:.1f} s simulated each), at the best rates:")
    print(f"  1 worker (measured): {10_000 / one / 60:.1f} min")
    print(f"  2 workers (measured): {10_000 / two / 60:.1f} min")
    for w in (8, 32, 128):
        print(f"  {w} workers (projected, {per_worker:.2f} flights/s per worker): {10_000 / (per_worker * w) / 60:.1f} min")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
