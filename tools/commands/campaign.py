"""`finhil campaign`: a Monte Carlo campaign of HIL runs on Dask, with its table and report."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

from finhil.tools import campaign
from finhil.tools.commands._args import scheduler_address, whole
from finhil.tools.output import emit_json, staged_output
from finhil.tools.spec.args import add_spec_argument, requirements_of


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run (or resume) the campaign into --out: images, cases on Dask, table, report."""
    # deferred: the campaign stack (pyarrow, dask), only when `finhil campaign` runs
    # (every command module is imported to build the parser)
    from finhil.tools.campaign import driver
    from finhil.tools.campaign import table as table_mod
    from finhil.tools.campaign.criteria import folder_requirements
    from finhil.tools.campaign.report import write_report
    from finhil.tools.campaign.spec import load
    from finhil.tools.campaign.table import write_table

    spec = load(args.spec, requirements_of(args))  # a bad --spec or criterion: refused here
    if args.cases is not None:
        spec = spec.with_cases(args.cases)
    if args.workers is not None and args.workers < 1:
        raise driver.CampaignError(f"--workers must be at least 1, got {args.workers}")
    driver.check_size(spec, given=args.cases is not None)
    driver.check_arms(spec)  # a bad arm here, in one line: not in every worker
    in_place = driver.resumes_in_place(args.out, args.resume)

    def say(line: str) -> None:
        if not args.json:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    t0 = time.perf_counter()
    # a new campaign is made beside DIR and renamed into place once its cluster is up; from its
    # first kept case on, DIR is the campaign's store (kept for --resume whatever happens)
    with staged_output(args.out, driver.OWNED, in_place=in_place) as staged:
        spec = driver.prepare_folder(spec, staged.path, args.resume,
                                     keep_count=args.cases is None)
        driver.check_size(spec, given=args.cases is not None)  # a resumed folder's count
        spec = spec.with_requirements(folder_requirements(staged.path, args.requirements))
        driver.build_images(spec, staged.path, say)
        progress = not args.json and sys.stderr.isatty()
        try:
            with contextlib.ExitStack() as stack:
                client = None
                if not in_place:
                    client = stack.enter_context(driver.client_for(args.workers,
                                                                   args.scheduler))
                    staged.commit()
                done = driver.run_cases(spec, staged.path, workers=args.workers,
                                        scheduler=args.scheduler, progress=progress, say=say,
                                        client=client, on_row=lambda _row: staged.keep())
        except KeyboardInterrupt:
            if staged.committed:
                kept = len(table_mod.finished(staged.path, spec.total_cases))
                sys.stderr.write(f"finhil campaign: {kept} of {spec.total_cases} cases kept "
                                 f"in {staged.path}; add --resume to continue\n")
            raise
        out = staged.path
        table = write_table(out, done.rows)
        files = write_report(spec, done.rows, out)
    wall = time.perf_counter() - t0
    passed = {a.name: sum(r["verdict"] == "pass" for r in done.rows if r["arm"] == a.name)
              for a in spec.arms}
    result = {"campaign": spec.name, "out": str(out), "cases": done.total,
              "kept_before": done.kept_before, "computed": done.computed,
              "passed": passed, "wall_s": wall, "table": str(table),
              "report": str(files[0]), "dashboard": done.dashboard}
    if args.json:
        emit_json(result)
        return 0
    say(f"{spec.name}: {done.total} cases ({done.computed} run now, {done.kept_before} kept "
        f"from before) in {wall:.1f} s; passed " + ", ".join(
            f"{k} {v}/{spec.cases}" for k, v in passed.items()))
    say(f"wrote {table}, {files[0]}, {files[1]} and {len(files) - 2} plots in {out / 'plots'}")
    say(f"rerun a case: finhil run --campaign {out} --case N --out DIR")
    return 0


def _shipped_names() -> str:
    """The shipped campaigns' names, from their files (finhil/tools/campaign/campaigns, the
    folder `spec.resolve` reads; listed without importing the campaign code)."""

    folder = Path(campaign.__file__).resolve().parent / "campaigns"
    return ", ".join(sorted(p.stem for p in folder.glob("*.toml")))


def register(sub: argparse._SubParsersAction) -> None:
    """Add `finhil campaign` to the parser."""
    p = sub.add_parser("campaign", help="Monte Carlo robustness: many HIL runs of sampled plants "
                                        "on Dask, a table and a report")
    p.add_argument("spec", metavar="SPEC", help="a campaign file, or the name of a shipped one "
                                                f"({_shipped_names()})")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--cases", type=int, default=None,
                   help="plant samples per arm (default: the campaign file's)")
    p.add_argument("--workers", type=whole(1, 1024, "processes"), default=None,
                   help="processes of the local Dask cluster (default: this machine's cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None, type=scheduler_address,
                   help="run on an existing Dask cluster (e.g. tcp://127.0.0.1:8786) instead")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign in DIR: finished cases are kept, not rerun")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON, no progress")
    add_spec_argument(p)
    p.set_defaults(func=cmd_campaign)
