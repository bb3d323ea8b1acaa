"""The runner's command line: ``run`` (the default) drives targets from the bundle's controller; ``record`` drives a
calibration protocol (or the evaluation's runs) and writes the session; ``evaluate-plan`` shows the evaluation's runs.
All share the drivers, the power bound and the output-off guarantee.

    python runner.py --targets 3.0:30,1.2:40 --driver dry-run
    python runner.py --csv moves.csv --driver sim                       # the project's simulated bench
    python runner.py --csv moves.csv --driver visa --resource ASRL/dev/ttyUSB0::INSTR --profile profiles/generic-cv.yaml
    python runner.py record --protocol fig2a --material nylon --load-g 50 --max-power-w 4 --driver visa ...

Safety, on every path: powers are clamped to [0, P_max]; targets outside the training envelope are refused
(``--allow-extrapolation`` overrides); a move whose members disagree by more than ``--max-std-w`` is sent the
ensemble's power blended with the bundle's branch-aware fallback by their precisions (``--on-uncertain fallback``:
the fallback alone; ``refuse``: refused; ``--force`` plays the ensemble); plans
that hold power longer than ``--max-hold-s`` are refused; the output is switched off on normal exit, on any
exception, on Ctrl-C and on SIGTERM; a watchdog stops the run and switches off when the instrument stops answering.
Setpoints are validated before anything is sent. Every command and measurement goes to a timestamped CSV log.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import math
import signal
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .bundle import Bundle
from .drivers import Driver, DryRunDriver, SimDriver, VirtualCamera, VisaDriver, load_profile
from .errors import RunnerError, Terminated, WatchdogTripped
from .execution import execute
from .planning import (
    DEFAULT_MAX_HOLD_S,
    UNCERTAIN_POLICIES,
    EnsemblePower,
    format_plan,
    make_plan,
    parse_targets,
    read_targets_csv,
)
from .record import PROTOCOLS, Camera, CameraHook, check_sessions, protocol_sessions, record_session

RECORD_MAX_HOLD_S = 4 * 3600.0  # a session of Fig. 2A at the paper's 40 s dwell lasts 75 min


def _driver_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--driver", choices=("dry-run", "sim", "visa"), default="dry-run")
    p.add_argument("--log", default=None, help="CSV log (default runner-log-<UTC time>.csv; 'none' disables)")
    p.add_argument("--period-s", type=float, default=0.1, help="measurement (and software CP loop) period")
    p.add_argument("--resource",
                   help="visa: resource string, e.g. TCPIP::192.168.1.5::INSTR or ASRL/dev/ttyUSB0::INSTR")
    p.add_argument("--profile", help="visa: SCPI profile (.yaml or .json), see profiles/")
    p.add_argument("--visa-library", default="", help="visa: PyVISA backend, e.g. @py (pyvisa-py) or @sim")
    p.add_argument("--watchdog-s", type=float, default=2.0, help="visa: stop after this long without an answer")
    p.add_argument("--seed", type=int, default=0, help="sim: noise seed")
    p.add_argument("--sim-dose-j", type=float, default=0.0,
                   help="sim: the specimen's age, the energy it has dissipated before (0: a fresh specimen)")
    p.add_argument("--sim-override", action="append", default=[], metavar="KEY=VALUE",
                   help="sim: a bench parameter, dotted as in params.yaml's bench.overrides (e.g. "
                        "variability.ambient_drift_k=0); repeat for several")
    p.add_argument("--yes", action="store_true", help="visa: do not ask for confirmation before powering")


def build_parser() -> argparse.ArgumentParser:
    """``run``: the deployed controller's targets (what ``runner.py`` does without a subcommand)."""
    p = argparse.ArgumentParser(prog="runner.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawTextHelpFormatter)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--targets", help="displacement_mm:hold_s,… e.g. 3.0:30,1.2:40")
    what.add_argument("--csv", help="CSV with the columns displacement_mm,hold_s")
    p.add_argument("--bundle", default=None, help="deployed bundle folder (default: the runner's folder)")
    p.add_argument("--start-mm", type=float, default=None,
                   help="where the actuator is now (default: the low end of the trained range, unpowered)")
    p.add_argument("--max-std-w", type=float, default=None, help="refuse moves whose ensemble std is larger")
    p.add_argument("--max-hold-s", type=float, default=DEFAULT_MAX_HOLD_S,
                   help=f"refuse plans holding power longer than this, in all or in one move (default "
                        f"{DEFAULT_MAX_HOLD_S:g} s)")
    p.add_argument("--allow-extrapolation", action="store_true", help="plan moves outside the training envelope")
    p.add_argument("--force", action="store_true", help="run moves whose ensemble std exceeds the threshold")
    p.add_argument("--on-uncertain", choices=list(UNCERTAIN_POLICIES), default=None,
                   help="a move whose ensemble std exceeds the threshold: blend the ensemble's power with the "
                        "bundle's branch-aware fallback by their precisions, play the fallback alone, or refuse it "
                        "(default: the bundle's deploy.on_uncertain)")
    _driver_arguments(p)
    return p


def build_record_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="runner.py record", description="Drive a calibration protocol on the supply "
                                "and write each session in the data contract's form (power_log.csv, session.json).")
    p.add_argument("--protocol", choices=PROTOCOLS, required=True,
                   help="fig1a: sample training; fig1b: the 0–6 W loop; fig2a: every ordered pair of levels at each "
                        "dwell (one session per dwell); csv: --protocol-csv")
    p.add_argument("--protocol-csv", help="csv: a file with the columns power_w,hold_s")
    p.add_argument("--levels-w", default="0:4:0.4", help="fig2a: min:max:step (default the paper's 11 levels)")
    p.add_argument("--dwells-s", default="20,30,40", help="fig2a: one session per dwell")
    p.add_argument("--protocol-seed", type=int, default=20240613, help="fig2a: the order of the pairs")
    p.add_argument("--precondition-s", type=float, default=60.0, help="fig2a: hold at the lowest level first")
    p.add_argument("--session-transitions", type=int, default=0,
                   help="fig2a: cut each dwell's circuit into sessions of at most this many transitions, each started "
                        "from rest after its own preconditioning (rest the element about an hour between them); "
                        "0: one session per dwell, the paper's (the pipeline records nylon with 11: "
                        "params.yaml acquire.session_transitions)")
    p.add_argument("--material", help="session.json: material (e.g. nylon; default the bundle's)")
    p.add_argument("--load-g", type=float, required=True, help="session.json: the hanging load (g)")
    p.add_argument("--session", default="evaluation", help="evaluation: the session's folder name")
    _plan_arguments(p)
    p.add_argument("--contraction", choices=("up", "down"), default="up", help="session.json: image direction")
    p.add_argument("--out", default="recordings", help="sessions are written to OUT/<material>/<session>/")
    p.add_argument("--max-power-w", type=float, default=None,
                   help="the power bound (default: the profile's limits.power_w; one of them is required)")
    p.add_argument("--max-hold-s", type=float, default=RECORD_MAX_HOLD_S,
                   help=f"refuse sessions longer than this (default {RECORD_MAX_HOLD_S:g} s)")
    p.add_argument("--camera-start", help="a command started before the first power (e.g. an ffmpeg recording)")
    p.add_argument("--camera-stop", help="a command run after the output is off (default: SIGINT to the start "
                                         "command)")
    p.add_argument("--camera-lead-s", type=float, default=2.0,
                   help="wait after starting the camera, and after the output is off before stopping it")
    p.add_argument("--virtual-camera", action="store_true",
                   help="sim: the bench's camera films the simulated muscle (a virtual rig: complete sessions)")
    _driver_arguments(p)
    return p


def _plan_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bundle", default=None, help="evaluation: the deployed bundle (default: the runner's folder)")
    p.add_argument("--targets", type=int, default=None, help="evaluation: the plan's first N targets (default all)")
    p.add_argument("--controllers", default=None,
                   help="evaluation: which controllers, comma-separated (default every one the plan holds)")
    p.add_argument("--repeats", type=int, default=None, help="evaluation: runs per target and controller "
                                                             "(default the evaluation's, five)")
    p.add_argument("--rest-s", type=float, default=None,
                   help="evaluation: cooling at 0 W before every run (default five times the longest move)")
    p.add_argument("--plan-seed", type=int, default=0,
                   help="evaluation: which controller gets which order of the Williams design (a seeded draw)")


def build_plan_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="runner.py evaluate-plan", description="The bench evaluation's targets as "
                                "repeated runs of every controller on the rig: print the plan, optionally write it "
                                "as a power_w,hold_s CSV; record it with: runner.py record --protocol evaluation")
    _plan_arguments(p)
    p.add_argument("--csv", default=None, help="write the schedule here")
    return p


def _evaluation(args: argparse.Namespace, default_bundle: Path) -> tuple[Bundle, Any]:
    from .evaluation_plan import PLAN_FILE, build_protocol, load_plan

    bundle = Bundle.load(args.bundle or default_bundle)
    if PLAN_FILE not in bundle.manifest.get("sha256", {}):
        raise RunnerError(f"{bundle.folder} carries no {PLAN_FILE} (deployed before plans were shipped: deploy again)")
    plan = load_plan(bundle.folder / PLAN_FILE)
    if str(plan.get("registered_version")) != str(bundle.manifest.get("registered_version")):
        raise RunnerError(f"{PLAN_FILE} was planned for v{plan.get('registered_version')}, the bundle holds "
                          f"v{bundle.manifest.get('registered_version')}: evaluate and deploy again")
    controllers = [c.strip() for c in args.controllers.split(",")] if args.controllers else None
    protocol = build_protocol(plan, args.targets, controllers, args.repeats, args.rest_s, args.plan_seed,
                              bundle.max_power_w)
    return bundle, protocol


def evaluate_plan(argv: list[str], default_bundle: Path) -> int:
    args = build_plan_parser().parse_args(argv)
    try:
        bundle, protocol = _evaluation(args, default_bundle)
    except RunnerError as exc:
        print(f"runner: {exc}", file=sys.stderr)
        return 2
    windows = protocol.windows
    runs = {c: sum(w["controller"] == c for w in windows) for c in dict.fromkeys(w["controller"] for w in windows)}
    total = protocol.schedule.total_s
    print(f"evaluation plan for {bundle.manifest['registered_model']} v{bundle.manifest['registered_version']}: "
          f"{len(protocol.targets)} targets, runs per controller {runs}, {total / 3600:.2f} h on the supply")
    for w in windows[: min(len(windows), 8)]:
        print(f"  t={w['move_start_s']:9.1f} s  {w['target']:28s} {w['controller']:9s} repeat {w['repeat']}  "
              f"{w['power_w']:.4f} W for {w['duration_s']:g} s")
    if len(windows) > 8:
        print(f"  … {len(windows) - 8} more runs")
    clamped = sum(w["clamped"] for w in windows)
    if clamped:
        print(f"note: {clamped} runs' powers are clamped to P_max {bundle.max_power_w:g} W")
    print(f"rest before every run: {protocol.rest_s:g} s")
    print("record it: runner.py record --protocol evaluation --load-g G --driver visa … (the same --targets, "
          "--controllers, --repeats, --rest-s, --plan-seed)")
    if args.csv:
        from .evaluation_plan import write_protocol_csv

        write_protocol_csv(protocol, args.csv)
        print(f"schedule: {args.csv}")
    return 0


def parse_overrides(items: list[str]) -> dict[str, float]:
    """``KEY=VALUE`` items (numbers) as a bench overrides mapping; a malformed item is refused by name."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            if not sep or not key.strip():
                raise ValueError
            out[key.strip()] = float(value)
        except ValueError:
            raise RunnerError(f"--sim-override {item!r}: expected KEY=NUMBER, e.g. "
                              "variability.ambient_drift_k=0") from None
    return out


def make_driver(args: argparse.Namespace, material: str) -> Driver:
    if args.period_s <= 0 or args.watchdog_s <= 0:
        raise RunnerError("--period-s and --watchdog-s must be positive")
    if args.driver == "dry-run":
        return DryRunDriver()
    if args.driver == "sim":
        return SimDriver(material, seed=args.seed, start_dose_j=args.sim_dose_j,
                         overrides=parse_overrides(args.sim_override))
    if not args.resource or not args.profile:
        raise RunnerError("--driver visa needs --resource and --profile")
    return VisaDriver(args.resource, load_profile(args.profile), args.visa_library, args.watchdog_s)


def _log_path(args: argparse.Namespace) -> str | None:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")  # noqa: UP017 (the bundle runs on 3.9)
    return None if (args.log or "").lower() == "none" else (args.log or f"runner-log-{stamp}.csv")


def _confirm(args: argparse.Namespace, question: str = "power the actuator? [y/N] ") -> bool:
    if args.driver != "visa" or args.yes:
        return True
    if input(question).strip().lower() == "y":
        return True
    print("nothing was sent")
    return False


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated()


@contextmanager
def _signals() -> Iterator[None]:
    """SIGTERM unwinds like Ctrl-C; Ctrl-C works even when the shell started the runner with SIGINT ignored (a
    background job)."""
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)


def _guarded(body: Callable[[], int]) -> int:
    """Run ``body`` with the signal handlers; map every way a run stops to its exit code and message."""
    with _signals():
        try:
            return body()
        except WatchdogTripped as exc:
            print(f"runner: watchdog: {exc}; output switched off", file=sys.stderr)
            return 3
        except RunnerError as exc:
            print(f"runner: {exc}", file=sys.stderr)
            return 2
        except (KeyboardInterrupt, Terminated):
            print("runner: interrupted; output switched off", file=sys.stderr)
            return 130


def run(argv: list[str], default_bundle: Path) -> int:
    from .runlog import RunLog

    args = build_parser().parse_args(argv)
    try:
        setpoints = parse_targets(args.targets) if args.targets else read_targets_csv(args.csv)
        bundle = Bundle.load(args.bundle or default_bundle)
        steps = make_plan(bundle, setpoints, args.start_mm, args.max_std_w, args.allow_extrapolation, args.force,
                          max_hold_s=args.max_hold_s, on_uncertain=args.on_uncertain)
        print(format_plan(bundle, steps))
        driver = make_driver(args, bundle.manifest["material"])
    except RunnerError as exc:
        print(f"runner: {exc}", file=sys.stderr)
        return 2
    if not _confirm(args):
        return 1
    log_path = _log_path(args)
    log = RunLog(log_path, driver.now)

    def body() -> int:
        controller = EnsemblePower(bundle.ensemble, bundle.envelope)
        max_std = math.inf if args.force else (bundle.manifest["max_std_w"] if args.max_std_w is None
                                                else args.max_std_w)
        execute(steps, driver, log, bundle.max_power_w, args.period_s, controller, max_std,
                on_uncertain=args.on_uncertain or bundle.on_uncertain)
        if isinstance(driver, SimDriver):
            print(f"sim: final displacement {driver.measure().get('displacement_mm', float('nan')):.3f} mm "
                  f"(target {steps[-1].df_mm:.3f} mm)")
        return 0

    try:
        return _guarded(body)
    finally:
        log.close()
        if log_path:
            print(f"log: {log_path}")


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.replace(":", ",").split(",") if v.strip()]
    except ValueError:
        raise RunnerError(f"{what} {text!r}: expected numbers separated by ',' or ':'") from None


def record(argv: list[str], default_bundle: Path) -> int:
    args = build_record_parser().parse_args(argv)
    try:
        levels = _floats(args.levels_w, "--levels-w")
        if len(levels) != 3 or levels[2] <= 0 or levels[1] <= levels[0]:
            raise RunnerError(f"--levels-w {args.levels_w!r}: expected min:max:step with max > min and step > 0")
        if args.session_transitions < 0:
            raise RunnerError(f"--session-transitions {args.session_transitions}: expected 0 (one session per dwell) "
                              "or a positive number of transitions per session")
        bundle, evaluation = _evaluation(args, default_bundle) if args.protocol == "evaluation" else (None, None)
        if args.material is None:
            if bundle is None:
                raise RunnerError("--material is required (session.json names the material)")
            args.material = bundle.manifest["material"]
        sessions = protocol_sessions(args.protocol, args.protocol_csv, (levels[0], levels[1], levels[2]),
                                     tuple(_floats(args.dwells_s, "--dwells-s")), args.protocol_seed,
                                     args.precondition_s, evaluation, args.session, args.session_transitions)
        profile = load_profile(args.profile) if args.profile else {}
        bound = args.max_power_w if args.max_power_w is not None else (profile.get("limits") or {}).get("power_w")
        if bound is None and bundle is not None:
            bound = bundle.max_power_w
        if bound is None or not math.isfinite(float(bound)) or float(bound) <= 0:
            raise RunnerError("record needs a power bound: --max-power-w, or limits.power_w in the --profile (an "
                              "evaluation takes the bundle's P_max)")
        check_sessions(sessions, float(bound), args.max_hold_s)
        if args.virtual_camera and (args.driver != "sim" or args.camera_start):
            raise RunnerError("--virtual-camera films the sim driver's bench: use it with --driver sim, without "
                              "--camera-start")
        make_driver(args, args.material)  # its arguments checked now, before anything is asked; each session
        #   opens its own driver (and its own log)
    except RunnerError as exc:
        print(f"runner: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) / args.material
    total = sum(s.schedule.total_s for s in sessions)
    print(f"record: {args.protocol}: {len(sessions)} session(s), {total / 60:.1f} min in all, powers bounded to "
          f"{float(bound):g} W, into {out}/")
    for s in sessions:
        print(f"  {s.name}: {len(s.schedule.levels)} holds, {s.schedule.total_s:g} s")
    if not _confirm(args):
        return 1
    meta = {"material": args.material, "load_g": args.load_g, "contraction": args.contraction,
            "driver": args.driver, "instrument": args.resource or args.driver, "period_s": args.period_s,
            "max_power_w": float(bound)}
    def body() -> int:
        for k, s in enumerate(sessions):
            session_driver = make_driver(args, args.material)
            camera: Camera = (VirtualCamera(session_driver, args.seed + k)
                              if args.virtual_camera and isinstance(session_driver, SimDriver)
                              else CameraHook(args.camera_start, args.camera_stop))
            folder = record_session(s, session_driver, out, meta, float(bound), args.period_s, camera,
                                    args.camera_lead_s)
            if not args.virtual_camera:
                print(f"record: fill in {folder / 'session.json'}: the camera's fields (video, fps, calibration, "
                      "marker_roi_px); video_start_in_log_s is 'auto' (estimated from the motion) unless you know "
                      "it")
        return 0

    return _guarded(body)


def main(argv: list[str] | None = None, default_bundle: Path | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    here = default_bundle or Path.cwd()
    if argv and argv[0] == "record":
        return record(argv[1:], here)
    if argv and argv[0] == "evaluate-plan":
        return evaluate_plan(argv[1:], here)
    if argv and argv[0] == "run":
        argv = argv[1:]
    return run(argv, here)
