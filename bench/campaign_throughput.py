"""Campaign throughput: the same N runs one after another (`--serial`) and as Ray tasks on this machine, in runs per
hour both ways and their ratio (issue 32's goal: at least 1.8x on this 2-core machine); then a 2-node Ray cluster
(ray.cluster_utils.Cluster, 1 CPU each) with the worker node killed mid-campaign: every run accounted for, none
twice, the report complete.

    .venv/bin/python bench/campaign_throughput.py [--runs 12] [--speedup 5] [--skip-cluster]

The runs: missions/formation.yaml (takeoff, line, circle, a drift, land: about 25 sim s) with 2 and 3 vehicles over
seeds 0.. (N/2 seeds), at `--speedup`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ground_station.campaign import load_campaign  # noqa: E402
from ground_station.campaign.bundle import check_missions  # noqa: E402
from ground_station.campaign.execute import run_campaign  # noqa: E402
from ground_station.campaign.report import write_report  # noqa: E402
from ground_station.campaign.spec import fault_step_available  # noqa: E402
from ground_station.campaign.store import RECORDS, Store  # noqa: E402
from swarm_cli.fly_cmd import scenario_obstacles  # noqa: E402


def campaign_file(d: Path, runs: int, speedup: float, name: str) -> Path:
    seeds = list(range(max(1, runs // 2)))
    text = (f"name: {name}\nmissions: [{REPO / 'missions' / 'formation.yaml'}]\nvehicles: [2, 3]\n"
            f"seeds: {seeds}\nspeedup: {speedup:g}\ntimeout_s: 120\nretries: 2\n")
    path = d / f"{name}.yaml"
    path.write_text(text)
    return path


def machine() -> str:
    cpu = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, load {os.getloadavg()[0]:.1f} at start"


def check_accounted(out: Path, camp) -> dict:
    """Every row has exactly one record; counts of outcomes."""
    ids = [json.loads(line)["id"] for line in (out / RECORDS).read_text().splitlines() if line.strip()]
    per = Counter(ids)
    store = Store(out)
    want = {r.id for r in camp.rows}
    return {"rows": len(want), "records": len(ids), "missing": sorted(want - set(per)),
            "twice": sorted(i for i, n in per.items() if n > 1),
            "outcomes": dict(Counter(store.records[i]["outcome"] for i in want if i in store.records)),
            "hosts_pids": len({(store.records[i].get("host"), store.records[i].get("pid")) for i in want
                               if i in store.records})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--skip-cluster", action="store_true")
    args = ap.parse_args()
    import ray
    print(machine(), flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="campaign-bench-"))
    camp = load_campaign(campaign_file(tmp, args.runs, args.speedup, "bench"))
    bundles = check_missions(camp, fault_step_available(), scenario_obstacles)
    n = len(camp.rows)
    quiet = lambda s: None  # noqa: E731

    t0 = time.monotonic()
    s_serial = run_campaign(camp, bundles, tmp / "serial", serial=True, progress=quiet)
    serial_s = time.monotonic() - t0
    print(f"serial: {n} runs in {serial_s:.0f} s = {n / serial_s * 3600:.0f} runs/h ({s_serial.line()})", flush=True)

    t0 = time.monotonic()
    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False, configure_logging=False)
    s_ray = run_campaign(camp, bundles, tmp / "ray", progress=quiet)
    ray_s = time.monotonic() - t0
    ray.shutdown()
    print(f"ray (local, {os.cpu_count()} CPUs, start-up included): {n} runs in {ray_s:.0f} s = "
          f"{n / ray_s * 3600:.0f} runs/h ({s_ray.line()})", flush=True)
    print(f"ratio ray/serial: {serial_s / ray_s:.2f}x (goal 1.8x)", flush=True)
    same = [r.id for r in camp.rows if Store(tmp / "serial").records[r.id]["outcome"]
            == Store(tmp / "ray").records[r.id]["outcome"]]
    print(f"same outcome serial vs ray: {len(same)}/{n} rows", flush=True)
    diffs = [abs(Store(tmp / "serial").records[r.id]["closest_m"] - Store(tmp / "ray").records[r.id]["closest_m"])
             for r in camp.rows if Store(tmp / "serial").records[r.id].get("closest_m") is not None
             and Store(tmp / "ray").records[r.id].get("closest_m") is not None]
    if diffs:
        print(f"closest approach serial vs ray: max difference {max(diffs) * 100:.1f} cm, median "
              f"{sorted(diffs)[len(diffs) // 2] * 100:.1f} cm over {len(diffs)} rows", flush=True)

    if args.skip_cluster:
        return 0
    from ray.cluster_utils import Cluster
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    worker = cluster.add_node(num_cpus=1)
    ray.init(address=cluster.address, log_to_driver=False, configure_logging=False)
    cluster.wait_for_nodes()
    camp2 = load_campaign(campaign_file(tmp, args.runs, args.speedup, "cluster"))
    bundles2 = check_missions(camp2, fault_step_available(), scenario_obstacles)
    done = threading.Event()
    killed: list[float] = []
    said: list[str] = []

    def progress(line: str) -> None:
        said.append(line)
        if line.startswith("[") and not killed and sum(s.startswith("[") for s in said) >= 2:
            done.set()

    def killer() -> None:
        done.wait()
        time.sleep(2.0)                      # mid-run on both nodes
        killed.append(sum(s.startswith("[") for s in said))
        cluster.remove_node(worker, allow_graceful=False)
        print("cluster: worker node killed", flush=True)

    threading.Thread(target=killer, daemon=True).start()
    t0 = time.monotonic()
    s_cl = run_campaign(camp2, bundles2, tmp / "cluster", progress=progress)
    cl_s = time.monotonic() - t0
    report = write_report(camp2, Store(tmp / "cluster"), tmp / "cluster")
    acc = check_accounted(tmp / "cluster", camp2)
    cells = report.read_text().count('class="c"')
    print(f"cluster (2 nodes x 1 CPU, worker killed after {killed[0] if killed else '-'} of {len(camp2.rows)} "
          f"results were in): {s_cl.line()}; {cl_s:.0f} s", flush=True)
    print(f"cluster accounting: {acc['rows']} rows, {acc['records']} records, missing {acc['missing']}, twice "
          f"{acc['twice']}, outcomes {acc['outcomes']}; report cells {cells}/{acc['rows']}", flush=True)
    ray.shutdown()
    cluster.shutdown()
    ok = not acc["missing"] and not acc["twice"] and cells == acc["rows"]
    print(f"results in {tmp}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
