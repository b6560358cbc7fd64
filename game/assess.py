"""`python main.py assess spasticity ...`: the robot-measured spasticity assessment
(`therapy.spasticity`) run headless with a virtual patient, printed, written as JSON and
optionally stored with the patient. Owns only the command line: parsing, refusals
before anything moves, the printout."""

from __future__ import annotations

import argparse
import sys


def _speeds(value: str) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in value.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speeds must be comma-separated numbers [m/s], "
                                         f"got {value!r}") from None
    return out


def build_parser() -> argparse.ArgumentParser:
    from main import MAX_SEED, PATIENTS, ROBOTS, _choice, _record_as, _seed
    from therapy.spasticity import DEFAULT_SPEEDS_M_S, DIRECTIONS

    p = argparse.ArgumentParser(
        prog="main.py assess", description="Measure spasticity with the robot: "
        "constant-velocity stretches of the relaxed arm, the stretch reflex's velocity "
        "threshold and gain fitted to the force-speed relation")
    p.add_argument("kind", type=_choice("assessment", ("spasticity",)),
                   help="what to assess: spasticity")
    p.add_argument("--robot", type=_choice("robot", ROBOTS), default="rehab3d",
                   help=f"robot: {', '.join(ROBOTS)} (default rehab3d)")
    p.add_argument("--patient", default="healthy",
                   help=f"virtual patient SPEC: a preset ({', '.join(PATIENTS)}) and parts, "
                        "e.g. 'healthy;spasticity:gain=12,threshold=0.2' (research guide)")
    p.add_argument("--device", type=_choice("device", ("sim", "can-emu")), default="sim",
                   help="sim (default) or can-emu (the CAN master against emulated drives)")
    p.add_argument("--seed", type=_seed, default=0, help=f"0..{MAX_SEED} (default 0)")
    p.add_argument("--speeds", type=_speeds, default=DEFAULT_SPEEDS_M_S, metavar="V,V,...",
                   help="hand speeds [m/s], increasing, the two slowest at most 0.06 "
                        f"(default {','.join(f'{v:g}' for v in DEFAULT_SPEEDS_M_S)})")
    p.add_argument("--repetitions", type=int, default=3, help="rounds over the speeds (3)")
    p.add_argument("--direction", type=_choice("direction", tuple(DIRECTIONS)),
                   default="extension", help="extension (away from the body, default) or "
                                             "flexion")
    p.add_argument("--length", type=float, default=None, metavar="METRES",
                   help="stretch length (default: the workspace's, at most 0.25 m)")
    p.add_argument("--force-limit", type=float, default=60.0, metavar="N",
                   help="a stretch whose force crosses this stops at once (default 60 N)")
    p.add_argument("--wait", type=float, default=4.0, metavar="SECONDS",
                   help="after a stop's release, before returning (default 4 s)")
    p.add_argument("--json", required=True, metavar="OUT.json", help="the result file")
    p.add_argument("--db", help="store the result in this records database")
    p.add_argument("--record-as", metavar="ID", type=_record_as,
                   help="the patient id to store under (default virtual-<preset>)")
    return p


def assess_main(argv: list[str]) -> int:
    from main import check_output_args, db_errors, refuse_db

    p = build_parser()
    args = p.parse_args(argv)
    check_output_args(p, args.json, args.db, args.record_as)
    from therapy.spasticity import AssessParams, run_headless_assessment

    params = AssessParams(speeds_m_s=args.speeds, repetitions=args.repetitions,
                          direction=args.direction, length_m=args.length,
                          force_limit_n=args.force_limit, wait_s=args.wait)
    try:
        out, _ = run_headless_assessment(params, args.robot, args.patient, args.seed,
                                         args.json, device=args.device, db_path=args.db,
                                         record_as=args.record_as)
    except db_errors() as exc:
        return refuse_db(exc, args.db)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for line in summary_lines(out):
        print(line)
    print(f"  wrote {args.json}")
    if args.db:
        print(f"  recorded as session {out['db_session_id']}"
              + ("" if out["db_assessment_id"] is None
                 else f", spasticity test {out['db_assessment_id']}") + f" in {args.db}")
    return 0


def summary_lines(out: dict) -> list[str]:
    """The assessment in words: the stretches, the fit with its intervals, the stops."""
    n = len(out["stretches"])
    stopped = [s for s in out["stretches"] if s["stopped"]]
    lines = [f"Spasticity assessment on {out['robot']}, patient {out['patient']}: {n} "
             f"stretches" + (f", {len(stopped)} stopped at the force limit" if stopped
                             else "") + ("" if out["completed"] else " (not completed)")]
    fit = out["fit"]
    if fit is None:
        lines.append("  no fit: " + ("the protocol did not complete" if not out["completed"]
                                     else "too few stretches measured"))
    else:
        g, (glo, ghi) = fit["gain_ns_per_m"], fit["gain_ci"]
        if fit["reflex"]:
            th, (tlo, thi) = fit["threshold_m_s"], fit["threshold_ci"]
            lines.append(f"  stretch reflex: threshold {th:.3f} m/s (95 % CI {tlo:.3f} .. "
                         f"{thi:.3f}), gain {g:.2f} N·s/m (95 % CI {glo:.2f} .. {ghi:.2f})")
        else:
            lines.append(f"  no measurable stretch reflex: gain {g:.2f} N·s/m (95 % CI "
                         f"{glo:.2f} .. {ghi:.2f} reaches zero)")
        lines.append(f"  passive resistance {fit['passive_n']:.2f} N + "
                     f"{fit['passive_damping_ns_per_m']:.2f} N·s/m x speed; residual SD "
                     f"{fit['residual_sd_n']:.2f} N")
    for e in out["events"]:
        if e["type"] in ("stop", "device_stop", "protective_stop", "ended"):
            lines.append(f"  {e['type']} at {e['t']} s: {e['detail']}")
    return lines
