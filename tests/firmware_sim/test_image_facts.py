"""The image as the source of the run's facts (issue 29 §2): one period and one largest rate,
content (and CRC) independent of where the repository is checked out, and the bench's defaults
in one registry (`finhil.defaults`) that every layer reads.

The image under test is the test run's one build (`tests/builds.py`).
"""

from __future__ import annotations

import ast
import hashlib
import json
import shutil
from pathlib import Path

import pytest
from image_support import resealed

from finhil import defaults
from finhil.bus.wire import WIRE
from finhil.firmware_sim.image import ImageError, from_dict, period_us_of
from finhil.firmware_sim.pitch_loop import reference_weight
from finhil.plant.vehicle import VEHICLE_DIR
from finhil.plant.vehicle import load as load_vehicle

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def raw(built: Path) -> dict:
    return json.loads((built / "img.json").read_text())


# ------------------------------------------------------------------------- one period, one rate


def test_the_largest_rate_is_the_registrys_for_builder_and_loader(raw: dict) -> None:
    """An image at the registry's largest rate (its period agreeing) loads; one hertz more is
    refused in one line naming rate_hz and the limit — the builder's limit and the loader's are
    one number (they were 200 and 10,000)."""
    top = defaults.MAX_RATE_HZ

    def at(rate: int):
        def edit(r: dict) -> None:
            r.update(rate_hz=rate, period_us=period_us_of(rate))
            if "pitch_loop" in r:  # its lag's weight is the period's (firmware_sim.pitch_loop)
                r["pitch_loop"]["reference_weight"] = reference_weight(period_us_of(rate) / 1e6)
        return edit

    ok = from_dict(resealed(raw, at(top)), "top.json")
    assert (ok.rate_hz, ok.period_us) == (top, round(1e6 / top))
    with pytest.raises(ImageError) as info:
        from_dict(resealed(raw, at(top + 1)), "fast.json")
    msg = str(info.value)
    assert msg.startswith("fast.json: rate_hz") and f"1..{top}" in msg and "\n" not in msg


@pytest.mark.parametrize("rate, period", [(10, 99_999), (10, 100_001), (3, 333_334), (7, 1)])
def test_a_period_that_disagrees_with_the_rate_is_refused(raw: dict, rate: int,
                                                          period: int) -> None:
    """Both stored, checked one against the other: a microsecond off either way is refused in
    one line that names both numbers and the period the rate gives."""
    with pytest.raises(ImageError) as info:
        from_dict(resealed(raw, lambda r: r.update(rate_hz=rate, period_us=period)), "p.json")
    msg = str(info.value)
    assert f"rate_hz {rate} and period_us {period} disagree" in msg
    assert f"period of {round(1e6 / rate)} µs" in msg and "\n" not in msg


@pytest.mark.parametrize("period", [100_000.0, "100000", True, None])
def test_a_period_that_is_not_a_whole_number_is_refused(raw: dict, period: object) -> None:
    with pytest.raises(ImageError, match=r"^p\.json: period_us must be a whole number"):
        from_dict(resealed(raw, lambda r: r.update(period_us=period)), "p.json")


def test_the_builder_stores_the_period_the_loader_derives() -> None:
    """period_us_of is the builder's rounding and the loader's check: 1e6 / rate to the
    nearest µs, at every rate the bench builds."""
    for rate in range(1, defaults.MAX_RATE_HZ + 1):
        assert period_us_of(rate) == round(1_000_000 / rate)
        assert abs(period_us_of(rate) * rate - 1_000_000) <= rate / 2


# ------------------------------------------------------------- independent of the checkout


def test_a_shipped_vehicle_is_recorded_by_name_and_hash_only(built: Path, raw: dict) -> None:
    """The design and the image name the shipped vehicle they were made for by name and the
    sha256 of its bytes — no path, which differed between checkouts — and the image still
    says which vehicle it is for."""
    shipped = load_vehicle(None)
    for rec in (json.loads((built / "design.json").read_text())["vehicle"],
                raw["design"]["vehicle"]):
        assert rec == {"name": shipped.name, "sha256": shipped.sha256}
    img = from_dict(raw, "img.json")
    assert (img.vehicle.name, img.vehicle.sha256, img.vehicle.path) == (
        shipped.name, shipped.sha256, None)


def test_the_image_crc_is_the_same_from_two_checkouts(built: Path, raw: dict,
                                                      tmp_path: Path) -> None:
    """A design that recorded the shipped vehicle at another checkout's absolute path (two
    copies of the file in two folders, as two clones have it) builds the image byte for byte
    the shared build made: same content, same CRC."""
    from finhil.tools.firmware.build import FIN_ORDER, build_image

    art = json.loads((built / "design.json").read_text())
    vehicle = load_vehicle(None)
    fins = {f: {"max_deflection_rad": vehicle.fins[f].max_deflection_rad,
                "rate_limit_rad_s": vehicle.fins[f].rate_limit_rad_s} for f in FIN_ORDER}
    checkout = tmp_path / "elsewhere" / "plant" / "vehicles"
    checkout.mkdir(parents=True)
    copy = shutil.copy(Path(vehicle.path), checkout / Path(vehicle.path).name)
    art["vehicle"] = {**art["vehicle"], "path": str(copy)}
    image, _report = build_image(art, raw["design"]["sha256"], raw["rate_hz"], fins)
    assert image["crc32"] == raw["crc32"]
    assert image == raw


def test_an_image_that_recorded_a_path_still_loads(raw: dict) -> None:
    """Images built before (their vehicle with the absolute path it was read from) load as
    they did, the path kept as the hint it was."""
    old = resealed(raw, lambda r: r["design"]["vehicle"].update(path="/elsewhere/v.toml"))
    img = from_dict(old, "old.json")
    assert (img.vehicle.path, img.vehicle.sha256) == ("/elsewhere/v.toml",
                                                      raw["design"]["vehicle"]["sha256"])
    assert img.raw["crc32"] != raw["crc32"]


def test_the_record_is_the_same_at_any_path_of_the_shipped_bytes(tmp_path: Path) -> None:
    """Two copies of a shipped vehicle in two folders record the same; a vehicle that is not
    the shipped one of its name (edited bytes) keeps its path, the hint by which a run finds it
    again (the hash still decides)."""
    from finhil.tools.firmware.build import vehicle_record

    src = VEHICLE_DIR / f"{defaults.VEHICLE}.toml"
    recs = []
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        v = load_vehicle(str(shutil.copy(src, tmp_path / folder / src.name)))
        recs.append(vehicle_record(v.name, v.sha256, v.path))
    assert recs[0] == recs[1] == {"name": defaults.VEHICLE,
                                  "sha256": hashlib.sha256(src.read_bytes()).hexdigest()}
    mine = tmp_path / "mine.toml"
    mine.write_bytes(src.read_bytes() + b"\n# tuned\n")
    v = load_vehicle(str(mine))
    assert vehicle_record(v.name, v.sha256, v.path) == {"name": v.name, "sha256": v.sha256,
                                                         "path": str(mine)}


# -------------------------------------------------------------------- the defaults registry


def test_every_registry_entry_says_what_it_is_and_its_unit() -> None:
    """Each default: a value, a unit (empty for a name), a sentence; the module's constants
    are the registry's values."""
    consts = {"controller": defaults.CONTROLLER, "vehicle": defaults.VEHICLE,
              "rate_hz": defaults.RATE_HZ, "max_rate_hz": defaults.MAX_RATE_HZ,
              "scenario": defaults.SCENARIO, "requirements": defaults.REQUIREMENTS,
              "bus": defaults.BUS}
    assert set(defaults.defaults) == set(consts)
    for name, d in defaults.defaults.items():
        assert d.value == consts[name] and isinstance(d.unit, str) and len(d.what) > 20
        assert name.endswith(("_hz", "_bps")) == bool(d.unit)
    assert defaults.CONTROLLER in defaults.CONTROLLER_NAMES
    assert set(defaults.SCENARIO) == set(defaults.CONTROLLER_NAMES)
    assert 1 <= defaults.RATE_HZ <= defaults.MAX_RATE_HZ


def test_the_layers_read_their_defaults_from_the_registry() -> None:
    """The bench's defaults as the command line, the plant, the bus, the builder and the
    requirements see them are the registry's, and the shipped files they name exist."""
    from finhil.bus import load, transport
    from finhil.plant import vehicle
    from finhil.tools.cli import build_parser
    from finhil.tools.design.controllers import CONTROLLERS
    from finhil.tools.firmware import build
    from finhil.tools.spec import requirements

    assert (vehicle.DEFAULT_VEHICLE, transport.DEFAULT_SPEC, build.DEFAULT_RATE_HZ,
            requirements.DEFAULT) == (defaults.VEHICLE, defaults.BUS, defaults.RATE_HZ,
                                      defaults.REQUIREMENTS)
    assert WIRE.bitrate() == load.DEFAULT_BITRATE  # a wire fact: the DBC's, not a default
    assert tuple(CONTROLLERS) == defaults.CONTROLLER_NAMES
    assert (VEHICLE_DIR / f"{defaults.VEHICLE}.toml").is_file()
    assert all((REPO / "scenarios" / f"{s}.toml").is_file() for s in defaults.SCENARIO.values())
    parser = build_parser()
    build_argv = ["firmware", "build", "--design", "d.json", "--out", "i.json"]
    for argv, dest, want in ((["design", "--out", "d"], "controller", defaults.CONTROLLER),
                             (build_argv, "rate_hz", defaults.RATE_HZ)):
        assert getattr(parser.parse_args(argv), dest) == want, argv


def test_code_names_the_controllers_by_the_constants() -> None:
    """No module of the product spells a controller's name as a string of its own (the
    constants in `finhil.defaults` do): data files and help text may, code compares and
    indexes by PSI_ZDOT and R_THETA."""
    found = []
    for folder in ("bus", "plant", "firmware_sim", "tools", "datafiles", "scripts", "bench"):
        for path in sorted((REPO / folder).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            helps = {id(kw.value) for node in ast.walk(tree) if isinstance(node, ast.Call)
                     for kw in node.keywords if kw.arg == "help"}
            found += [f"{path.relative_to(REPO)}:{node.lineno}" for node in ast.walk(tree)
                      if isinstance(node, ast.Constant) and node.value in
                      defaults.CONTROLLER_NAMES and id(node) not in helps]
    assert found == []
