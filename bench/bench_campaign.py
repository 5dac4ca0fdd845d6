"""Benchmark of campaigns (issue 18 §4): appendix-c-length cases (600 s simulated, the psi-zdot
nominal image against sampled plants) on a local Dask cluster of 1 and of 2 workers, measured
side by side in one run:

- cases per minute at 1 and 2 workers (the cluster's start apart, and with it), and the scaling
  efficiency (rate at 2 / (2 × rate at 1));
- the per-case overhead beyond the run itself: inside a case (sampling, trim, image and
  scenario, summary, temporary folder: its wall time less the session's), and of Dask (the
  workers' busy time per case less the case's own wall time), against the same cases run
  in-process with no Dask;
- memory per worker (resident set size after the cases).

    python bench/bench_campaign.py [--cases 8] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from finhil.defaults import PSI_ZDOT

CAMPAIGN = """name = "bench"
seed = 7
cases = {cases}
speed_kn = {{ uniform = [28.0, 32.0] }}
[[arm]]
image = "{image}"
scenario = "appendix-c"
[coefficients.group.Z]
equations = ["Z"]
error = {{ uniform = [-0.1, 0.1] }}
[coefficients.group.M]
equations = ["M"]
error = {{ uniform = [-0.1, 0.1] }}
"""


def rss_mb() -> float:
    """This process's resident set size in MB (run on each worker)."""
    import psutil

    return psutil.Process().memory_info().rss / 1e6


def on_cluster(spec, out: Path, workers: int) -> dict:
    """The campaign's cases on a new local cluster of `workers` (as `finhil campaign` sends
    them); the cluster's start, the cases' wall time, each row, the workers' memory."""
    from distributed import as_completed

    from finhil.tools.campaign.case import run_case
    from finhil.tools.campaign.driver import client_for

    t0 = time.perf_counter()
    with client_for(workers, None) as client:
        client.wait_for_workers(workers)
        t1 = time.perf_counter()
        futs = [client.submit(run_case, spec, i, str(out), pure=False)
                for i in range(spec.total_cases)]
        rows = [f.result() for f in as_completed(futs)]
        t2 = time.perf_counter()
        mem = list(client.run(rss_mb).values())
    return {"start_s": t1 - t0, "cases_s": t2 - t1, "rows": rows, "worker_rss_mb": mem}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from finhil.tools.campaign.case import run_case
    from finhil.tools.campaign.spec import load
    from finhil.tools.session.run import prepare

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        image = prepare(tmp, PSI_ZDOT, None, None, None)
        path = tmp / "bench.toml"
        path.write_text(CAMPAIGN.format(cases=args.cases, image=image))
        spec = load(str(path))
        t0 = time.perf_counter()
        serial = [run_case(spec, i, tmp) for i in range(spec.total_cases)]
        serial_s = time.perf_counter() - t0
        res = {w: on_cluster(spec, tmp, w) for w in (1, 2)}
    n = spec.total_cases
    case_s = statistics.mean(r["wall_s"] for r in serial)
    run_s = statistics.mean(r["run_wall_s"] for r in serial)
    out = {"cases": n, "sim_s_per_case": 600.0,
           "in_process": {"cases_per_min": 60 * n / serial_s, "case_wall_s": case_s,
                          "session_wall_s": run_s, "overhead_in_case_s": case_s - run_s}}
    for w, r in res.items():
        busy = statistics.mean(x["wall_s"] for x in r["rows"])
        out[f"workers_{w}"] = {
            "cluster_start_s": r["start_s"], "cases_s": r["cases_s"],
            "cases_per_min": 60 * n / r["cases_s"],
            "cases_per_min_with_start": 60 * n / (r["cases_s"] + r["start_s"]),
            "case_wall_s": busy,
            "dask_overhead_per_case_s": r["cases_s"] * w / n - busy,
            "worker_rss_mb": r["worker_rss_mb"]}
    out["scaling_efficiency"] = out["workers_2"]["cases_per_min"] / (
        2 * out["workers_1"]["cases_per_min"])
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    ip = out["in_process"]
    print(f"{n} appendix-c cases (600 s simulated each), psi-zdot nominal image, sampled plants")
    print(f"  in-process, no Dask: {ip['cases_per_min']:.1f} cases/min; a case "
          f"{ip['case_wall_s']:.2f} s of which the session {ip['session_wall_s']:.2f} s "
          f"(overhead inside a case {ip['overhead_in_case_s']:.3f} s)")
    for w in (1, 2):
        r = out[f"workers_{w}"]
        print(f"  {w} worker(s): {r['cases_per_min']:.1f} cases/min "
              f"({r['cases_per_min_with_start']:.1f} with the cluster's start of "
              f"{r['cluster_start_s']:.1f} s); a case {r['case_wall_s']:.2f} s on a worker, "
              f"Dask's overhead {r['dask_overhead_per_case_s']:.3f} s per case; worker RSS "
              + ", ".join(f"{m:.0f}" for m in r["worker_rss_mb"]) + " MB")
    print(f"  scaling efficiency 1 → 2 workers: {100 * out['scaling_efficiency']:.0f} % "
          f"(machine load shared with others: see uptime)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
