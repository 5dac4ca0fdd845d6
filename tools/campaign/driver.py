"""The campaign driver: the campaign folder, the nominal images, the cases on Dask, resume.

DIR holds `campaign.toml` (the campaign file as given), `campaign.json` (its hash and the number
of plant samples in force), `images/<arm>/` (each arm's nominal design and image, built once and
reused on resume), `cases/` (one file per finished case), `results.parquet` and the report.

The cases go to a Dask cluster: by default a local one of `workers` processes (one thread each:
a case is CPU-bound Python) bound to 127.0.0.1, dashboard included; or an existing cluster at
`scheduler` (its workers need finhil installed and this folder at the same path). Each finished
case is kept at once, so an interrupted campaign resumes where it stopped and recomputes nothing
that was finished.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import logging
import os
import shutil
import signal
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from finhil.firmware_sim.image import ImageError
from finhil.firmware_sim.image import load as load_image
from finhil.tools.campaign import table
from finhil.tools.campaign.case import IMAGES, arm_folder, image_path, run_case
from finhil.tools.campaign.criteria import RECORD
from finhil.tools.campaign.spec import CampaignError, CampaignSpec, from_dict
from finhil.tools.output import LOCK_NAME, write_atomic
from finhil.tools.session.run import prepare
from finhil.tools.session.scenario import ScenarioError
from finhil.tools.session.scenario import load as load_scenario

SPEC_COPY = "campaign.toml"
STATE = "campaign.json"
#: The most cases (plant samples × arms) a campaign may hold: at about a second of a core per
#: case, 100,000 cases are a day of a 2-core machine's time (and their table about 200 MB
#: in memory when the report is made). More is refused in one line before anything is made.
MAX_CASES = 100_000
#: Cases submitted to the cluster at a time, per worker: the driver holds at most this many
#: futures (and never a list of every case), so its memory does not grow with the campaign.
IN_FLIGHT_PER_WORKER = 4
#: What a campaign folder holds (a new campaign clears these from a reused folder, only these).
OWNED = (SPEC_COPY, STATE, RECORD, "images/", "cases/", "results.parquet", "report.json",
         "report.md", "plots/")


@dataclass
class Outcome:
    """What a campaign call did: cases in the campaign, already kept, computed now; the rows."""

    total: int
    kept_before: int
    computed: int
    rows: list[dict]
    wall_s: float
    dashboard: str | None = None


def recorded_spec(out: Path, reqs=None) -> CampaignSpec:
    """The campaign a folder holds: its exact copy of the campaign file (paths in it resolved
    against the original's folder, as when it ran) with the number of samples in force, its
    criteria over the requirement set `reqs` (the one the folder keeps)."""
    out = Path(out)
    state_path = out / STATE
    if not state_path.is_file():
        raise CampaignError(f"{out} holds no campaign ({STATE} is missing)")
    try:
        state = json.loads(state_path.read_text())
        raw = (out / SPEC_COPY).read_bytes()
        cases = int(state["cases"])
        source = str(state["source"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise CampaignError(f"{state_path}: unreadable campaign state ({exc})") from None
    sha = hashlib.sha256(raw).hexdigest()
    if sha != state.get("sha256"):
        raise CampaignError(f"{out / SPEC_COPY}: changed since the campaign ran (sha256 "
                            f"{sha[:12]}…, recorded {str(state.get('sha256'))[:12]}…)")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CampaignError(f"{out / SPEC_COPY}: not valid TOML: {exc}") from None
    return from_dict(data, source, sha, reqs).with_cases(cases)


def check_size(spec: CampaignSpec, given: bool = False) -> None:
    """A campaign beyond MAX_CASES is refused in one line naming where its number came from
    (`--cases`, or the file's `cases`)."""
    if spec.total_cases > MAX_CASES:
        where = "--cases" if given else f"{spec.path}: [cases]"
        arms = len(spec.arms)
        raise CampaignError(f"{where} {spec.cases} × {arms} arm{'s' * (arms != 1)} is "
                            f"{spec.total_cases} cases, more than the {MAX_CASES} a campaign "
                            "may hold")


def check_arms(spec: CampaignSpec) -> None:
    """Every arm's scenario loads and suits the arm's controller (an image arm: the image's):
    found here, before any folder or cluster, in one line naming the file and the arm — not in
    every Dask worker."""
    for i, arm in enumerate(spec.arms):
        key = f"arm[{i}]"
        try:
            controller = arm.controller or load_image(Path(arm.image)).controller
        except (ImageError, ValueError, OSError) as exc:
            raise CampaignError(f"{spec.path}: [{key}.image] {exc}") from None
        try:
            load_scenario(arm.scenario).for_controller(controller)
        except ScenarioError as exc:
            raise CampaignError(f"{spec.path}: [{key}.scenario] {exc}") from None


def resumes_in_place(out: Path, resume: bool) -> bool:
    """Whether a campaign continues in `out` as it is (it holds a campaign: with --resume its
    store, kept whatever happens; without, refused by prepare_folder) rather than being made
    new beside it and renamed into place. `--resume` of a folder with other things in it but
    no campaign is refused here."""
    out = Path(out)
    if (out / STATE).is_file():
        return True
    if resume and out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir()):
        raise CampaignError(f"{out} holds no campaign to resume ({STATE} is missing)")
    return False


def prepare_folder(spec: CampaignSpec, out: Path, resume: bool,
                   keep_count: bool = False) -> CampaignSpec:
    """Make or check DIR: a new campaign in an empty folder, or the same campaign to resume.
    Returns the spec to run; `keep_count`: on resume, the number of samples the folder's
    campaign ran with (not the file's: `--resume` without `--cases` continues what it was)."""
    out = Path(out)
    state_path = out / STATE
    if state_path.is_file():
        if not resume:
            raise CampaignError(f"{out} holds a campaign already: add --resume to continue it, "
                                "or choose another --out")
        old = json.loads(state_path.read_text())
        if old.get("sha256") != spec.sha256:
            raise CampaignError(f"{out} holds another campaign ({old.get('source')}, sha256 "
                                f"{str(old.get('sha256'))[:12]}…), not {spec.path}")
        if keep_count and isinstance(old.get("cases"), int):
            spec = spec.with_cases(old["cases"])
    elif resume and any(p.name != LOCK_NAME for p in out.iterdir()):
        raise CampaignError(f"{out} holds no campaign to resume ({STATE} is missing)")
    spec_bytes = Path(spec.path).read_bytes()
    if not (out / SPEC_COPY).is_file():
        (out / SPEC_COPY).write_bytes(spec_bytes)
    write_atomic(state_path, json.dumps({"source": spec.path, "sha256": spec.sha256,
                                         "name": spec.name, "seed": spec.seed,
                                         "cases": spec.cases,
                                         "total_cases": spec.total_cases}, indent=1) + "\n")
    return spec


def build_images(spec: CampaignSpec, out: Path, say: Callable[[str], None]) -> None:
    """Design and build the nominal image of every arm that names a controller, once: an image
    already in DIR (a resumed campaign) is reused."""
    for arm in spec.arms:
        if arm.image is not None:
            continue
        path = image_path(spec, arm, out)
        if path.is_file():
            try:
                load_image(path)
                continue
            except (ImageError, ValueError, OSError):
                pass
        folder = Path(out) / IMAGES / arm_folder(arm)
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        say(f"designing ({arm.design} choices) and building the nominal {arm.controller} image "
            f"at {spec.rate_hz} Hz into {folder}")
        prepare(folder, arm.controller, None, None, None, spec.rate_hz, choices=arm.design)


@contextlib.contextmanager
def client_for(workers: int | None, scheduler: str | None) -> Iterator[object]:
    """A Dask client: on the cluster at `scheduler`, or on a new local cluster of `workers`
    single-threaded processes (default: this machine's cores) on 127.0.0.1."""
    # deferred: dask's distributed, a heavy optional dependency, only when a campaign runs
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise CampaignError(f"--workers must be at least 1, got {n}")
    with _workers_ignore_sigint():
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address="127.0.0.1:0",
                               silence_logs=logging.ERROR, memory_limit=0)
    with cluster, Client(cluster) as client:
        yield client


@contextlib.contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Start worker processes with SIGINT ignored (inherited through exec, and Python then keeps
    it so): Ctrl-C reaches the whole process group, but only the driver should answer it — it
    keeps what finished and closes the cluster, with no traceback from every worker."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def dashboard_of(client) -> str | None:
    """The cluster's dashboard address, when it has one."""
    try:
        return client.dashboard_link
    except (AttributeError, KeyError):
        return None


class _Progress:
    """Cases done, the pass rate so far and the time left (tqdm on a terminal; silent else)."""

    def __init__(self, total: int, initial: int, rows: list[dict], enabled: bool) -> None:
        self.passed = sum(r["verdict"] == "pass" for r in rows)
        self.done = len(rows)
        self.bar = None
        if enabled:
            self.bar = tqdm(total=total, initial=initial, unit="case", dynamic_ncols=True)
            self._postfix()

    def _postfix(self) -> None:
        if self.bar is not None and self.done:
            self.bar.set_postfix_str(f"pass {100 * self.passed / self.done:.1f} %")

    def add(self, row: dict) -> None:
        self.done += 1
        self.passed += row["verdict"] == "pass"
        if self.bar is not None:
            self.bar.update(1)
            self._postfix()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def pending_cases(total: int, done: set[int], order: Sequence[int] | None = None
                  ) -> Iterator[int]:
    """The cases still to run, one at a time (an iterator: never a list of every case)."""
    return (i for i in (order if order is not None else range(total)) if i not in done)


def submit_bounded(submit: Callable[[int], object], indices: Iterator[int], limit: int,
                   completed) -> Iterator[object]:
    """Submit `indices` with at most `limit` futures in flight, each finished future yielded
    as it finishes and replaced by the next index: `completed` is an `as_completed` (Dask's:
    futures can be added while it is iterated)."""
    for i in itertools.islice(indices, limit):
        completed.add(submit(i))
    for fut in completed:
        yield fut  # the caller is done with it before the next one goes out
        nxt = next(indices, None)
        if nxt is not None:
            completed.add(submit(nxt))


def run_cases(spec: CampaignSpec, out: Path, *, workers: int | None = None,
              scheduler: str | None = None, progress: bool = False,
              order: Sequence[int] | None = None, on_row: Callable[[dict], None] | None = None,
              say: Callable[[str], None] = lambda s: None, client=None) -> Outcome:
    """Run every case of the campaign not yet kept in `out` on Dask and keep each as it
    finishes. `order`: the order cases are submitted in (default: by index). `on_row` sees each
    finished row after it is kept. `client`: a Dask client already connected (else one is made
    from `workers` or `scheduler` when there is work). Cases are generated and submitted a few
    per worker at a time (`submit_bounded`)."""
    out = Path(out)
    t0 = time.perf_counter()
    total = spec.total_cases
    done = table.finished(out, total)
    computed = 0
    link = None
    if len(done) < total:
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(client_for(workers, scheduler))
            link = dashboard_of(client)
            if link:
                say(f"dask dashboard: {link}")
            computed = _compute(spec, out, client, pending_cases(total, done, order),
                                _Progress(total, len(done), table.read_rows(out, total),
                                          progress), on_row)
    rows = table.read_rows(out, total)
    return Outcome(total, len(done), computed, rows, time.perf_counter() - t0, link)


def _compute(spec: CampaignSpec, out: Path, client, indices: Iterator[int], bar: _Progress,
             on_row: Callable[[dict], None] | None) -> int:
    """The cases of `indices` on the cluster, each kept as it finishes; how many."""
    # deferred: dask's distributed, a heavy optional dependency
    from distributed import as_completed

    workers = max(1, len(client.scheduler_info().get("workers", {})))
    in_flight: set = set()

    def submit(i: int):
        fut = client.submit(run_case, spec, i, str(out), pure=False,
                            key=f"finhil-case-{spec.sha256[:12]}-{i}")
        in_flight.add(fut)
        return fut

    computed = 0
    try:
        for fut in submit_bounded(submit, indices, IN_FLIGHT_PER_WORKER * workers,
                                  as_completed()):
            in_flight.discard(fut)
            row = fut.result()
            table.save_case(out, row)
            computed += 1
            bar.add(row)
            if on_row is not None:
                on_row(row)
    finally:
        bar.close()
        for f in in_flight:
            f.cancel()
    return computed
