"""`swarm campaign FILE.yaml`: a matrix of scripted mission runs (docs/campaigns.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from swarm_cli.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = ("exit status: 0 every row ran and met its expectation; 1 a row missed its expectation or was lost; "
                "2 the campaign file or an option was refused (nothing ran)")
    p.add_argument("campaign", help="campaign YAML file (see docs/campaigns.md)")
    p.add_argument("--out", default=None, metavar="DIR", help="results directory (default campaigns/<name>)")
    p.add_argument("--resume", action="store_true", help="continue in DIR: skip the rows already done")
    p.add_argument("--address", default=None, metavar="RAY_ADDR",
                   help="join this Ray cluster (e.g. HEAD_IP:6379, or auto); default: a local Ray instance")
    p.add_argument("--serial", action="store_true", help="run the rows one after another in this process, no Ray")
    p.add_argument("--keep-logs", action="store_true", help="keep every run's MCAP (default: only those that "
                   "missed their expectation)")
    p.add_argument("--row", action="append", default=[], metavar="ID",
                   help="run only this row (its id or a unique prefix), even if done; repeatable")
    p.add_argument("--num-cpus", type=int, default=None, metavar="N",
                   help="CPUs of the local Ray instance (default: all); ignored with --address")
    p.add_argument("--dry-run", action="store_true", help="validate and list the rows, run nothing")


def run(args: argparse.Namespace) -> int:
    from ground_station.campaign.bundle import check_missions
    from ground_station.campaign.execute import run_campaign
    from ground_station.campaign.report import write_report
    from ground_station.campaign.spec import fault_step_available, load_campaign, row_label
    from ground_station.campaign.store import RECORDS, Store
    from swarm_cli.fly_cmd import scenario_obstacles

    camp = load_campaign(args.campaign)                        # refused here, before anything runs
    bundles = check_missions(camp, fault_step_available(), scenario_obstacles)
    out = Path(args.out) if args.out else Path("campaigns") / camp.name
    if args.dry_run:
        for r in camp.rows:
            print(f"{r.id}  {row_label(r)}  expect {r.expect.text()}")
        print(f"{len(camp.rows)} rows")
        return 0
    if (out / RECORDS).exists() and not (args.resume or args.row):
        n = len(Store(out).records)
        raise UserError(f"{out}: holds results of {n} runs already; pass --resume to continue that campaign, or "
                        "choose another --out")
    if args.serial and args.address:
        raise UserError("--serial runs without Ray; it takes no --address")
    print(f"campaign '{camp.name}': {len(camp.rows)} rows -> {out}", flush=True)
    ray_init = {"num_cpus": args.num_cpus} if args.num_cpus and not args.address else None
    summary = run_campaign(camp, bundles, out, serial=args.serial, address=args.address, keep_logs=args.keep_logs,
                           only=args.row or None, progress=lambda s: print(s, flush=True), ray_init=ray_init)
    report = write_report(camp, Store(out), out)
    print(summary.line())
    print(f"results: {out / 'results.csv'}; report: {report}")
    return 0 if summary.failed == 0 and summary.lost == 0 else 1
