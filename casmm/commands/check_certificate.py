"""``casmm check-certificate FILE``: re-prove a certificate file from the model alone
(:func:`casmm.theory.rigorous.certificate.check_certificate`)."""

from __future__ import annotations

import sys

from casmm.commands._common import EXIT_NEGATIVE, EXIT_OK, print_json, whole


def _run(args) -> int:
    from casmm.theory.rigorous.certificate import check_certificate, read_certificate

    doc = read_certificate(args.file)          # ConfigError (exit 2) for a file that is not a certificate
    if not args.quiet:
        print(f"casmm check-certificate: re-proving {doc['certificate']} on t in {doc['t_range']} "
              f"(budget {args.budget or doc.get('budget')} boxes per constant)", file=sys.stderr, flush=True)
    out = check_certificate(doc, budget=args.budget)
    if args.json:
        print_json(out, "casmm-check-certificate-1", indent=1)
    else:
        print(f"certificate {out['certificate']}: {'ACCEPTED' if out['accepted'] else 'REJECTED'}")
        for f in out["failed"]:
            print(f"  failed: {f}")
    return EXIT_OK if out["accepted"] else EXIT_NEGATIVE


def add_parser(sub) -> None:
    """Register ``casmm check-certificate`` on the sub-command parsers ``sub``."""
    p = sub.add_parser("check-certificate", help="re-prove a certificate file (casmm verify --certificate-out) "
                                                 "from the model alone; exit 4 when rejected")
    p.add_argument("file", help="certificate JSON file (schema casmm-certificate-1)")
    p.add_argument("--budget", type=whole(1, 1_000_000), default=None,
                   help="branch-and-bound boxes per constant (default: the file's)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_run)
