"""``crossmon keys create|list|revoke``: gateway API keys (the key is printed once)."""

from __future__ import annotations

import argparse
import sys

from app.commands._service import add_data_dir, session_factory, settings_from_args

NAME = "keys"
HELP = "Create, list or revoke gateway API keys scoped to crossings."


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    create = sub.add_parser(
        "create", help="create a key; it is printed alone on the last line of stdout"
    )
    create.add_argument("--name", required=True, help="gateway name")
    create.add_argument(
        "--crossing",
        action="append",
        required=True,
        metavar="CODE",
        help="crossing the key may upload to (repeat for several)",
    )
    add_data_dir(create)
    ls = sub.add_parser("list", help="list keys (never the secrets)")
    add_data_dir(ls)
    revoke = sub.add_parser("revoke", help="revoke a key by id or prefix")
    revoke.add_argument("key", help="key id, prefix, or the whole key")
    add_data_dir(revoke)


def run(args: argparse.Namespace) -> int:
    from app.db import crossings as crossings_repo
    from app.db import gateway_keys as repo

    settings = settings_from_args(args)
    factory = session_factory(settings)
    with factory() as session:
        if args.action == "create":
            crossings = []
            for code in dict.fromkeys(args.crossing):
                crossing = crossings_repo.get_by_code(session, code)
                if crossing is None:
                    print(f"error: no crossing with code {code!r}", file=sys.stderr)
                    return 1
                crossings.append(crossing)
            key, plaintext = repo.create_key(session, args.name, crossings)
            session.commit()
            print(
                f"gateway key {key.id} ({key.prefix}) for {args.name}, crossings "
                f"{', '.join(c.code for c in crossings)}. Shown once; store it now:"
            )
            print(plaintext)
            return 0
        if args.action == "list":
            print(
                f"{'id':>4} {'prefix':<14} {'name':<20} {'crossings':<24} {'last used':<26} revoked"
            )
            for k in repo.list_keys(session):
                codes = ",".join(sorted(c.code for c in k.crossings))
                print(
                    f"{k.id:>4} {k.prefix:<14} {k.name:<20} {codes:<24} "
                    f"{k.last_used_at.isoformat() if k.last_used_at else '-':<26} "
                    f"{k.revoked_at.isoformat() if k.revoked_at else '-'}"
                )
            return 0
        # revoke
        target = args.key
        parts = repo.split_key(target)
        key = None
        if parts is not None:
            key = repo.get_key_by_prefix(session, parts[0])
        elif target.isdigit():
            key = repo.get_key(session, int(target))
        if key is None:
            key = repo.get_key_by_prefix(session, target)
        if key is None:
            print(f"error: no key {target!r}", file=sys.stderr)
            return 1
        repo.revoke(session, key)
        session.commit()
        print(f"gateway key {key.id} ({key.prefix}) revoked at {key.revoked_at.isoformat()}")
    return 0
