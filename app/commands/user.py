"""``crossmon user create|list|token|disable``: people who use the dashboard and the API."""

from __future__ import annotations

import argparse
import datetime as dt
import getpass
import os
import sys

from app.commands._service import add_data_dir, session_factory, settings_from_args

NAME = "user"
HELP = "Create, list or disable users (viewer, engineer, admin) and issue API tokens."


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    create = sub.add_parser("create", help="create a user (password from a prompt or stdin)")
    create.add_argument("username")
    create.add_argument("--role", choices=("viewer", "engineer", "admin"), required=True)
    create.add_argument(
        "--password-stdin",
        action="store_true",
        help="read the password from the first line of stdin (for scripts); "
        "else CROSSMON_NEW_PASSWORD or an interactive prompt",
    )
    add_data_dir(create)
    ls = sub.add_parser("list", help="list users (never the password hashes)")
    add_data_dir(ls)
    token = sub.add_parser(
        "token", help="issue an API bearer token for a user; printed alone on the last line"
    )
    token.add_argument("username")
    token.add_argument("--name", default="cli", help="what the token is for")
    token.add_argument("--days", type=float, default=90.0, help="lifetime in days")
    add_data_dir(token)
    disable = sub.add_parser("disable", help="disable a user and end their sessions")
    disable.add_argument("username")
    add_data_dir(disable)


def _read_password(args: argparse.Namespace) -> str:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\n")
    if os.environ.get("CROSSMON_NEW_PASSWORD"):
        return os.environ["CROSSMON_NEW_PASSWORD"]
    first = getpass.getpass("password: ")
    if getpass.getpass("again: ") != first:
        raise ValueError("the two passwords differ")
    return first


def run(args: argparse.Namespace) -> int:
    from app.db import users as repo
    from app.db.models import utcnow

    settings = settings_from_args(args)
    with session_factory(settings)() as session:
        if args.action == "create":
            if repo.get_user(session, args.username) is not None:
                print(f"error: user {args.username!r} exists", file=sys.stderr)
                return 1
            try:
                user = repo.create_user(session, args.username, _read_password(args), args.role)
            except ValueError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1
            repo.audit(
                session, "cli", "user.create", target=user.username, details={"role": user.role}
            )
            session.commit()
            print(f"user {user.username} created with role {user.role}")
            return 0
        if args.action == "list":
            print(f"{'username':<24} {'role':<9} {'last login':<26} disabled")
            for u in repo.list_users(session):
                print(
                    f"{u.username:<24} {u.role:<9} "
                    f"{u.last_login_at.isoformat() if u.last_login_at else '-':<26} "
                    f"{u.disabled_at.isoformat() if u.disabled_at else '-'}"
                )
            return 0
        user = repo.get_user(session, args.username)
        if user is None:
            print(f"error: no user {args.username!r}", file=sys.stderr)
            return 1
        if args.action == "token":
            _row, plaintext = repo.open_session(
                session, user, kind="api", lifetime=dt.timedelta(days=args.days), name=args.name
            )
            repo.audit(
                session,
                "cli",
                "token.create",
                target=user.username,
                details={"name": args.name, "days": args.days},
            )
            session.commit()
            print(
                f"API token for {user.username} ({user.role}), valid {args.days:g} days. "
                "Shown once; store it now:"
            )
            print(plaintext)
            return 0
        user.disabled_at = utcnow()
        repo.audit(session, "cli", "user.disable", target=user.username)
        session.commit()
        print(f"user {user.username} disabled")
        return 0
