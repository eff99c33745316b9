"""``crossmon crossings add CODE ...`` / ``crossmon crossings list``: register, list."""

from __future__ import annotations

import argparse
import sys

from app.commands._service import add_data_dir, session_factory, settings_from_args

NAME = "crossings"
HELP = "Register a crossing (add) or list the registered crossings (list)."


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    add = sub.add_parser("add", help="register a crossing")
    add.add_argument("code", help="crossing code, e.g. HOR-22A")
    add.add_argument("--name")
    add.add_argument("--site")
    add.add_argument("--design", help="e.g. EV-60E, UIC60")
    add.add_argument("--direction", choices=["facing", "trailing"], help="traffic direction")
    add.add_argument("--pad", choices=["soft", "stiff"], help="rail pad type")
    add.add_argument("--radius-m", type=float, help="turnout radius, m")
    add.add_argument("--sensor-id")
    add.add_argument("--limit-mm", type=float, help="displacement limit, mm (default 3)")
    add_data_dir(add)
    ls = sub.add_parser("list", help="list crossings")
    add_data_dir(ls)


def run(args: argparse.Namespace) -> int:
    import re

    from app.api.schemas import CODE_PATTERN
    from app.db import crossings as repo

    settings = settings_from_args(args)
    factory = session_factory(settings)
    with factory() as session:
        if args.action == "list":
            rows = repo.list_crossings(session)
            print(f"{'code':<16} {'name':<24} {'design':<10} {'pad':<6} {'dir':<9} limit_mm")
            for c in rows:
                print(
                    f"{c.code:<16} {c.name or '':<24} {c.design or '':<10} {c.rail_pad or '':<6} "
                    f"{c.direction or '':<9} {c.disp_limit_mm:g}"
                )
            return 0
        if not re.match(CODE_PATTERN, args.code):
            print(f"error: {args.code!r} is not a valid crossing code", file=sys.stderr)
            return 2
        if args.limit_mm is not None and args.limit_mm <= 0:
            print("error: --limit-mm must be > 0", file=sys.stderr)
            return 2
        try:
            crossing = repo.create_crossing(
                session,
                args.code,
                name=args.name,
                site=args.site,
                design=args.design,
                direction=args.direction,
                rail_pad=args.pad,
                radius_m=args.radius_m,
                sensor_id=args.sensor_id,
                disp_limit_mm=args.limit_mm,
            )
            session.commit()
        except repo.CrossingExistsError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        print(f"crossing {crossing.code} registered (id {crossing.id})")
    return 0
