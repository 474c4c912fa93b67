"""The ``gaitdash`` command. With no arguments: the dashboard on http://127.0.0.1:8000 with the
demo session and the device emulator as the live source (``serve --emulator``), so a fresh
install shows everything without hardware. ``gaitdash demo`` prints the analysis table of the
built-in synthetic walk; ``serve``, ``emulate`` and ``data`` are the parts on their own.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    from fusion import FilterSettings, analyse_recording, synthetic, warm_up
    from fusion.rotations import geodesic_angle

    t0 = time.perf_counter()
    warm_up()
    t_warm = time.perf_counter() - t0
    walk = synthetic.walk(seed=args.seed, profile=args.profile)
    rec = walk.recording
    calibrations = synthetic.suit_calibrations(args.seed, args.profile)
    t1 = time.perf_counter()
    settings = FilterSettings.extended() if args.filter == "extended" else FilterSettings()
    result = analyse_recording(rec, settings, calibrations=calibrations,
                               strides=walk.stride_ranges())
    t_an = time.perf_counter() - t1
    n = rec.modules["pelvis"].n_samples
    rate = rec.config.sample_rate_hz or 0.0
    print(f"gaitdash demo — synthetic walk, profile '{args.profile}', seed {args.seed}: "
          f"7 modules × {n} samples at {rate:g} Hz ({n / max(rate, 1):.1f} s)")
    print(f"each module calibrated from its figure-eight; stage 1: the {args.filter} form; "
          f"analysed in {t_an * 1000:.0f} ms (kernel ready in {t_warm:.2f} s)\n")
    print("Stage 1 — orientation RMSE vs ground truth; agreement with the DMP per panel axis "
          "(paper Eq. 10, Figs. 5-6):\n  RMSE, bias [95 % limits of agreement], degrees")
    hdr = (f"{'segment':<12} {'truth°':>6}  {'DMP roll x':>24}  {'DMP pitch y':>24}  "
           f"{'DMP yaw z':>24}  {'n':>3}")
    print(hdr)
    print("-" * len(hdr))
    for seg, q in result.sensor_quat.items():
        err = np.degrees(geodesic_angle(q, walk.truth.sensor_quat[seg]))
        rmse = float(np.sqrt(np.nanmean(err**2)))
        cells = []
        agr = result.reference_agreement.get(seg)
        for axis in ("x_roll", "y_pitch", "z_yaw"):
            if agr is None:
                cells.append(f"{'—':>24}")
                continue
            s = agr.per_axis[axis]
            cells.append(f"{s.rmse:4.2f} {s.bias:+5.2f} [{s.loa_low:+5.2f},{s.loa_high:+5.2f}]")
        n_units = f"{agr.per_axis['x_roll'].n_eff:3.0f}" if agr is not None else ""
        print(f"{seg:<12} {rmse:6.2f}  " + "  ".join(cells) + f"  {n_units}")
    print("  n: independent units behind each interval (strides; 200 Hz samples are not "
          "independent)")
    if result.joint_angles_deg:
        print("\nStage 2 — joint angles vs ground truth (RMSE°, JCS: flexion, adduction, "
              "internal rotation)")
        print(f"{'joint':<12} {'flex':>6} {'add':>6} {'rot':>6}")
        for joint, ang in result.joint_angles_deg.items():
            err = ang - walk.truth.joint_angles_deg[joint]
            rm = np.sqrt(np.nanmean(err**2, axis=0))
            print(f"{joint:<12} {rm[0]:6.2f} {rm[1]:6.2f} {rm[2]:6.2f}")
        for knee, ang in result.constraint_knee_angles_deg.items():
            err = ang - walk.truth.joint_angles_deg[knee]
            rm = np.sqrt(np.nanmean(err**2, axis=0))
            print(f"{knee + ' †':<12} {rm[0]:6.2f} {rm[1]:6.2f} {rm[2]:6.2f}")
        if result.constraint_knee_angles_deg:
            print("  †: the shank's heading from the knee hinge instead of the magnetometer")
    for note in result.notes:
        print(f"note: {note}")
    flags = result.quality["pelvis"]
    print(f"\nquality (pelvis): dropped frames {flags.dropped_frames}, still period found "
          f"{flags.still_period_found}, stale magnetometer share "
          f"{(flags.mag_stale_or_invalid_share or 0) * 100:.0f} %")
    return 0


def _emulate(args: argparse.Namespace) -> int:
    """Run the device emulator on a pty in the foreground (``hardware.emulator``)."""
    from hardware.emulator import Emulator, Faults, run_foreground

    try:
        faults = Faults(garbage=args.garbage, drop=args.drop, bitflip=args.bitflip,
                        stall_every_s=args.stall_every, stall_s=args.stall_s,
                        disconnect_every_s=args.disconnect_every,
                        disconnect_s=args.disconnect_s)
        disturbance = None
        if args.disturb:
            from fusion.synthetic import MagDisturbance

            disturbance = MagDisturbance(module=args.disturb, strength_ut=args.disturb_ut)
        emulator = Emulator(mode=args.mode, seed=args.seed, profile=args.profile,
                            link=args.link, faults=faults, duration_s=args.duration,
                            record_limit=1000, mag_disturbance=disturbance)
        return run_foreground(emulator, sys.stdout)
    except (ValueError, OSError) as e:
        print(f"gaitdash emulate: {e}", file=sys.stderr)
        return 2


def _serve(args: argparse.Namespace) -> int:
    """The dashboard server: one process, one uvicorn worker (live state lives in memory)."""
    if args.workers != 1:
        print("gaitdash serve: refusing --workers > 1: the live link, viewers and WebSocket "
              "subscribers live in one process's memory", file=sys.stderr)
        return 2
    import uvicorn

    from app.main import create_app
    from app.settings import Settings

    try:
        settings = Settings.from_env(data_dir=args.data_dir, database_url=args.database_url,
                                     host=args.host, port=args.port,
                                     serial_port=args.serial_port, xbee_mode=args.xbee_mode,
                                     seed_demo=False if args.no_demo else None,
                                     extra={"emulator": True} if args.emulator else None)
    except ValueError as e:
        print(f"gaitdash serve: {e}", file=sys.stderr)
        return 2
    print(f"gaitdash dashboard: open http://{settings.host}:{settings.port}/ in a browser  "
          f"(data: {settings.data_dir}; Ctrl-C stops)", flush=True)
    # proxy_headers off: uvicorn would take X-Forwarded-For from any loopback peer as the
    # client; app.forwarded believes it only from GAITDASH_TRUSTED_PROXIES
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, workers=1,
                log_level=args.log_level, proxy_headers=False)
    return 0


def _data(args: argparse.Namespace) -> int:
    """Backup, restore, subject export and erasure (``app.backup``); the server must be
    stopped. Reading the audit log (``app.audit``) may run beside it."""
    from pathlib import Path

    from sqlalchemy.exc import SQLAlchemyError

    from app.backup import (
        BackupError,
        backup,
        erase_subject,
        export_subject,
        plan_erasure,
        restore,
    )
    from app.settings import Settings

    prog = f"gaitdash data {args.data_command}"
    try:
        settings = Settings.from_env(data_dir=args.data_dir, database_url=args.database_url)
    except ValueError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2
    try:
        if args.data_command == "backup":
            print(backup(settings, Path(args.out), skip_corrupt=args.skip_corrupt).summary())
        elif args.data_command == "restore":
            print(restore(Path(args.archive), settings, force=args.force).summary(settings))
        elif args.data_command == "export-subject":
            print(export_subject(settings, args.code, Path(args.out), args.owner).summary())
        elif args.data_command == "erase-subject":
            plan = erase_subject(settings, args.code, args.owner) if args.yes \
                else plan_erasure(settings, args.code, args.owner)
            print(plan.describe())
            return 1 if plan.leftovers else 0
        elif args.data_command == "audit":
            return _audit(settings, args)
    except BackupError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 1
    except SQLAlchemyError as e:
        print(f"{prog}: database error: {e}", file=sys.stderr)
        return 1
    return 0


def _audit(settings: Any, args: argparse.Namespace) -> int:
    """Print audit events, newest first, one a line; say on stderr when older ones exist."""
    from app.audit import format_event, read_events

    limit = args.limit or None
    events = read_events(settings, session_id=args.session, since=args.since,
                         limit=None if limit is None else limit + 1)
    for e in events[:limit]:
        print(format_event(e))
    if limit is not None and len(events) > limit:
        print(f"(older events not shown: --limit {limit}; --limit 0 shows all)",
              file=sys.stderr)
    return 0


def _utc_time(text: str) -> datetime:
    """``--since``: ISO 8601; without an offset it is UTC (as the audit log's times are)."""
    try:
        t = datetime.fromisoformat(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"not an ISO 8601 time: {text!r}") from e
    return t.astimezone(UTC).replace(tzinfo=None) if t.tzinfo else t


def _count(text: str) -> int:
    n = int(text)
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, not {n}")
    return n


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gaitdash", description=__doc__)
    sub = p.add_subparsers(dest="command")
    demo = sub.add_parser("demo", help="analyse the built-in synthetic walk, print the table")
    demo.add_argument("--profile", default="clean", choices=["ideal", "clean", "paper_hardware"])
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--filter", default="extended", choices=["extended", "paper"],
                      help="stage-1 form (default the extended one the dashboard uses)")
    demo.set_defaults(func=_demo)
    from fusion.conventions import MODULE_SEGMENTS
    from hardware.ports import EMULATOR_LINK_DEFAULT

    emu = sub.add_parser("emulate", help="emulate the suit on a pseudo-terminal (prints its path "
                         "first); stop with Ctrl-C / SIGTERM")
    emu.add_argument("--mode", default="at", choices=["at", "api1", "api2"],
                     help="XBee mode of the PC-side radio (default at)")
    emu.add_argument("--seed", type=int, default=0, help="synthetic walk and fault seed")
    emu.add_argument("--profile", default="clean", choices=["ideal", "clean", "paper_hardware"])
    emu.add_argument("--link", default=EMULATOR_LINK_DEFAULT,
                     help=f"stable symlink to the pty (default {EMULATOR_LINK_DEFAULT})")
    emu.add_argument("--duration", type=float, default=None, metavar="S",
                     help="stop after S seconds (default: run until interrupted)")
    emu.add_argument("--garbage", type=float, default=0.0, metavar="RATE",
                     help="random bytes inserted per byte sent")
    emu.add_argument("--drop", type=float, default=0.0, metavar="RATE",
                     help="probability that a byte is lost")
    emu.add_argument("--bitflip", type=float, default=0.0, metavar="RATE",
                     help="probability that a byte has one bit flipped")
    emu.add_argument("--stall-every", type=float, default=None, metavar="S",
                     help="go silent every S seconds (frames meanwhile are lost)")
    emu.add_argument("--stall-s", type=float, default=0.5, metavar="S", help="stall length")
    emu.add_argument("--disconnect-every", type=float, default=None, metavar="S",
                     help="close the pty pair every S seconds and reopen behind the same link")
    emu.add_argument("--disconnect-s", type=float, default=1.0, metavar="S",
                     help="how long the device stays unplugged")
    emu.add_argument("--disturb", default=None, metavar="MODULE",
                     choices=list(MODULE_SEGMENTS),
                     help="a local magnetic field at this module while the subject walks "
                          "(e.g. M6, the right shank)")
    emu.add_argument("--disturb-ut", type=float, default=30.0, metavar="UT",
                     help="its strength in µT (default 30)")
    emu.set_defaults(func=_emulate)

    srv = sub.add_parser("serve", help="run the server (FastAPI on uvicorn)")
    srv.add_argument("--host", default=None, help="default 127.0.0.1 (GAITDASH_HOST)")
    srv.add_argument("--port", type=int, default=None, help="default 8000 (GAITDASH_PORT)")
    srv.add_argument("--data-dir", default=None, help="GAITDASH_DATA_DIR")
    srv.add_argument("--database-url", default=None,
                     help="DATABASE_URL; default SQLite in the data directory")
    srv.add_argument("--serial-port", default=None, help="GAITDASH_SERIAL_PORT")
    srv.add_argument("--xbee-mode", default=None, choices=["at", "api1", "api2"])
    srv.add_argument("--workers", type=int, default=1, help="must be 1")
    srv.add_argument("--no-demo", action="store_true", help="do not add the demo session")
    srv.add_argument("--emulator", action="store_true",
                     help="attach the device emulator (a pty in the data directory) as the "
                          "live source")
    srv.add_argument("--log-level", default="info")
    srv.set_defaults(func=_serve)

    data = sub.add_parser("data", help="backup, restore, export or erase one subject "
                          "(stop the server first); read the audit log",
                          description="Work on the data directory and database directly: "
                          "stop the server first (nothing locks them).")
    where = argparse.ArgumentParser(add_help=False)
    where.add_argument("--data-dir", default=None, help="GAITDASH_DATA_DIR")
    where.add_argument("--database-url", default=None,
                       help="DATABASE_URL; default SQLite in the data directory")
    dsub = data.add_subparsers(dest="data_command", required=True)
    bk = dsub.add_parser("backup", parents=[where], help="rows as JSON + artifacts + a "
                         "manifest of sha256 checksums, in a tar (.tar.gz: compressed)")
    bk.add_argument("out", metavar="OUT.tar")
    bk.add_argument("--skip-corrupt", action="store_true",
                    help="leave out artifacts that fail their checksum (listed) instead of "
                         "refusing")
    rs = dsub.add_parser("restore", parents=[where], help="into an empty data directory and "
                         "database, after checking every checksum")
    rs.add_argument("archive", metavar="IN.tar")
    rs.add_argument("--force", action="store_true", help="replace a non-empty target")
    ex = dsub.add_parser("export-subject", parents=[where],
                         help="everything of one subject in a ZIP (data-access request)")
    ex.add_argument("code")
    ex.add_argument("out", metavar="OUT.zip")
    ex.add_argument("--owner", metavar="USERNAME", default=None,
                    help="the account whose subject this is (codes are per account)")
    er = dsub.add_parser("erase-subject", parents=[where],
                         help="delete a subject with their sessions, rows and files")
    er.add_argument("code")
    er.add_argument("--owner", metavar="USERNAME", default=None,
                    help="the account whose subject this is (codes are per account)")
    er.add_argument("--yes", action="store_true",
                    help="really erase (without it: print what would be removed)")
    au = dsub.add_parser("audit", parents=[where],
                         help="who viewed, exported, deleted … which session, when "
                              "(newest first; may run beside the server)")
    au.add_argument("--session", metavar="ID", default=None, help="only this session's events")
    au.add_argument("--since", metavar="ISO", type=_utc_time, default=None,
                    help="only events at or after this time (no offset given: UTC)")
    au.add_argument("--limit", metavar="N", type=_count, default=100,
                    help="at most N events (default 100; 0: all)")
    data.set_defaults(func=_data)

    user = sub.add_parser("user", help="accounts: add, list, disable, enable, passwd",
                          description="Accounts of the clinicians and administrators. A "
                          "password is read from standard input (--password-stdin) or "
                          "generated and printed once; only its argon2id hash is stored.")
    usub = user.add_subparsers(dest="user_command", required=True)
    ua = usub.add_parser("add", parents=[where], help="create an account")
    ua.add_argument("username")
    ua.add_argument("--role", default="clinician", choices=["clinician", "admin"])
    ua.add_argument("--password-stdin", action="store_true",
                    help="read the password from standard input (else one is generated)")
    usub.add_parser("list", parents=[where], help="the accounts (never their hashes)")
    for name, what in (("disable", "refuse its sign-in from now on"),
                       ("enable", "allow its sign-in again")):
        usub.add_parser(name, parents=[where], help=what).add_argument("username")
    up = usub.add_parser("passwd", parents=[where], help="set a new password")
    up.add_argument("username")
    up.add_argument("--password-stdin", action="store_true",
                    help="read the password from standard input (else one is generated)")
    user.set_defaults(func=_user)
    return p


def _user(args: argparse.Namespace) -> int:
    """``gaitdash user …`` on the configured database (migrated first, like the server)."""
    from sqlalchemy.exc import SQLAlchemyError

    from app.accounts import (
        AccountError,
        add_user,
        generate_password,
        list_users,
        set_disabled,
        set_password,
    )
    from app.db import Database, migrate
    from app.settings import Settings

    prog = f"gaitdash user {args.user_command}"
    try:
        settings = Settings.from_env(data_dir=args.data_dir, database_url=args.database_url)
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        migrate(settings.database_url)
        db = Database(settings.database_url)
    except (ValueError, SQLAlchemyError) as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 2

    def password() -> tuple[str, bool]:
        if args.password_stdin:
            return sys.stdin.readline().rstrip("\n"), False
        return generate_password(), True

    try:
        if args.user_command == "add":
            pw, generated = password()
            info = add_user(db, args.username, pw, args.role)
            print(f"added {info.role} {info.username}")
            if generated:
                print(f"password (shown once): {pw}")
        elif args.user_command == "list":
            for u in list_users(db):
                state = "disabled" if u.disabled else "active"
                print(f"{u.username:<24} {u.role:<10} {state:<9} id {u.id}  created "
                      f"{u.created_at:%Y-%m-%d %H:%M} password set "
                      f"{u.password_changed_at:%Y-%m-%d %H:%M} UTC")
        elif args.user_command in ("disable", "enable"):
            revoked = set_disabled(db, args.username, args.user_command == "disable")
            print(f"{args.username}: {args.user_command}d"
                  + (f"; {len(revoked)} sign-ins revoked (a running server cuts their "
                     "open connections within seconds)" if revoked else ""))
        elif args.user_command == "passwd":
            pw, generated = password()
            revoked = set_password(db, args.username, pw)
            print(f"{args.username}: password changed; {len(revoked)} sign-ins revoked")
            if generated:
                print(f"password (shown once): {pw}")
    except AccountError as e:
        print(f"{prog}: {e}", file=sys.stderr)
        return 1
    except SQLAlchemyError as e:
        print(f"{prog}: database error: {e}", file=sys.stderr)
        return 1
    finally:
        db.dispose()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:  # the dashboard, demo session and emulated suit included
        args = parser.parse_args(["serve", "--emulator", *(argv or [])])
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
