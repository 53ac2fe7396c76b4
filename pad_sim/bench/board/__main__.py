"""``python -m pad_sim.bench.board OUT``: build OUT/board/ from the run's records and serve it.

``--no-serve`` only builds (the pages open as files too); ``--port`` picks the port.
"""

from __future__ import annotations

import argparse
import functools
import http.server
from pathlib import Path

from pad_sim.bench.board import build_board


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pad_sim.bench.board", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path, help="a benchmark output folder (holds records.jsonl)")
    p.add_argument("--serve", action=argparse.BooleanOptionalAction, default=True,
                   help="serve the run folder over HTTP after building (default: yes)")
    p.add_argument("--port", type=int, default=8000, help="HTTP port (default 8000)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    args = p.parse_args(argv)
    if not (args.out / "records.jsonl").exists():
        p.error(f"{args.out} has no records.jsonl: not a benchmark output folder")
    index = build_board(args.out)
    print(f"board: {index}")
    if not args.serve:
        return 0
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(args.out))
    with http.server.ThreadingHTTPServer((args.host, args.port), handler) as httpd:
        print(f"serving http://{args.host}:{args.port}/board/index.html (Ctrl-C to stop)")
        try:
            httpd.serve_forever()
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
