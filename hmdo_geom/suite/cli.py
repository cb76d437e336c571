"""``hmdo evaluate --suite ROOT``: the command-line side of :func:`hmdo_geom.suite.evaluate_suite`.

The ``evaluate`` parser (``hmdo_geom/pipeline_cli.py``) hands its arguments here when ``--suite`` is given.
"""

from __future__ import annotations

import argparse
import logging
import time

log = logging.getLogger("hmdo.suite")

__all__ = ["parse_settings", "run_suite"]


def parse_settings(spec: str, flag: str, with_init: bool) -> tuple:
    """``"100x20U,500x5U"`` -> ((100, 20, "uniform"), (500, 5, "uniform")) (without init: pairs)."""
    import re

    out = []
    for item in (x.strip() for x in spec.split(",") if x.strip()):
        m = re.fullmatch(r"(\d+)x(\d+)([UOuo]?)", item)
        if m is None or (m.group(3) and not with_init):
            raise ValueError(f"{flag}: expected POPULATIONxITERATIONS{'[U|O]' if with_init else ''} items, got "
                             f"{item!r}")
        pop, its = int(m.group(1)), int(m.group(2))
        out.append((pop, its, "normal" if m.group(3).upper() == "O" else "uniform") if with_init else (pop, its))
    return tuple(out)


def run_suite(args: argparse.Namespace, evaluate_options) -> int:
    import sys

    from tqdm import tqdm

    from hmdo_geom.fileio import atomic_write_text, write_json
    from hmdo_geom.suite import SuiteOptions, evaluate_suite, find_pairs

    try:
        views = tuple(int(v) for v in args.views.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--views: expected comma-separated view counts, got {args.views!r}") from None
    opts = SuiteOptions(tables=tuple(t.strip() for t in args.tables.split(",") if t.strip()), views=views,
                        first_frame_settings=parse_settings(args.first_frame, "--first-frame", True),
                        tracking_settings=parse_settings(args.tracking, "--tracking", False),
                        resolve_full=args.resolve_full, evaluate=evaluate_options, workdir=args.workdir,
                        workers=args.workers,
                        table3_rows=tuple(r.strip() for r in args.table3_rows.split(",") if r.strip())
                        if args.table3_rows else None)
    pairs = find_pairs(args.suite, args.truth_root)
    bar = tqdm(total=len(pairs) * len(opts.tables), desc="suite", unit="table",
               disable=not log.isEnabledFor(logging.INFO))

    def progress(msg: str, done: int, total: int) -> None:
        bar.set_postfix_str(msg)
        bar.update(done - bar.n)

    t0 = time.perf_counter()
    try:
        res = evaluate_suite(pairs, opts, progress=progress)
    finally:
        bar.close()
    out = args.json if args.json is not None else args.suite / "suite.json"
    write_json(out, res.to_dict())
    md = res.markdown()
    atomic_write_text(args.suite / "suite.md", md)
    sys.stdout.write(md)
    failed = [s["name"] for s in res.sessions if s.get("error")]
    log.info("wrote %s and %s: %d of %d sequences evaluated (%.1f s)", out, args.suite / "suite.md",
             len(pairs) - len(failed), len(pairs), time.perf_counter() - t0)
    if failed:
        log.error("sequences not evaluated: %s", ", ".join(failed))
        return 1
    return 0
