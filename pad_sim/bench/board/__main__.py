"""``python -m pad_sim.bench.board RUN``: build RUN/board/ from the run's records and serve it.

``python -m pad_sim.bench.board RUN1 RUN2 [...] --out DIR``: rebuild each run's board and write
DIR/index.html, the runs compared episode by episode (pairs by agent, mode, scenario and seed;
the discordant pairs summarised), then serve the folder that holds DIR and the runs.

``--no-serve`` only builds (the pages open as files too); ``--port`` picks the port.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import os
from pathlib import Path

from pad_sim.bench.board import build_board
from pad_sim.bench.board.compare_runs import build_comparison
from pad_sim.bench.records import RECORDS_FILE, resolve_records_path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pad_sim.bench.board", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", type=Path, nargs="+", metavar="RUN",
                   help="a benchmark output folder (holds records.jsonl or records.jsonl.gz); "
                        "two or more: compare them (needs --out)")
    p.add_argument("--out", type=Path, default=None,
                   help="with two or more runs: the folder for the comparison page")
    p.add_argument("--serve", action=argparse.BooleanOptionalAction, default=True,
                   help="serve the pages over HTTP after building (default: yes)")
    p.add_argument("--port", type=int, default=8000, help="HTTP port (default 8000)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    args = p.parse_args(argv)
    for run in args.runs:
        if not resolve_records_path(run / RECORDS_FILE).exists():
            p.error(f"{run} has no {RECORDS_FILE} (or {RECORDS_FILE}.gz): not a benchmark "
                    "output folder")
    if len(args.runs) == 1:
        if args.out is not None:
            p.error("--out is for comparing two or more runs; one run's board is RUN/board/")
        index = build_board(args.runs[0])
        print(f"board: {index}")
        served, page = args.runs[0].resolve(), index.resolve()
    else:
        if args.out is None:
            p.error(f"comparing {len(args.runs)} runs needs --out DIR (where the comparison "
                    "page goes)")
        if args.out.exists() and not args.out.is_dir():
            p.error(f"--out {args.out} is a file; name a folder")
        index = build_comparison(args.runs, args.out)
        print(f"comparison: {index}")
        page = index.resolve()
        served = Path(os.path.commonpath([page.parent, *(r.resolve() for r in args.runs)]))
    if not args.serve:
        return 0
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(served))
    with http.server.ThreadingHTTPServer((args.host, args.port), handler) as httpd:
        rel = page.relative_to(served).as_posix()
        print(f"serving http://{args.host}:{args.port}/{rel} (Ctrl-C to stop)")
        try:
            httpd.serve_forever()
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
