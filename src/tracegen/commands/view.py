"""``tracegen view``: a forged dataset, an RGB-D/sim episode or a prediction in Rerun's 3D viewer."""

from __future__ import annotations

import argparse

from tracegen.commands.common import DeprecatedAlias, add_out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "source", help="forged dataset, RGB-D/sim episode folder, prediction folder, or trace .npz"
    )
    out = parser.add_mutually_exclusive_group()
    add_out(out, "write a Rerun recording (open it with: rerun FILE)", required=False, metavar="FILE.rrd")
    out.add_argument(
        "--save",
        dest="out",
        action=DeprecatedAlias,
        new="-o/--out",
        metavar="FILE.rrd",
        help=argparse.SUPPRESS,
    )
    out.add_argument("--serve", action="store_true", help="serve a local web viewer until Ctrl-C")
    parser.add_argument("--port", type=int, default=9090, help="web viewer port with --serve (default 9090)")
    parser.add_argument("--grpc-port", type=int, default=9876, help="data port with --serve (default 9876)")
    parser.add_argument("--limit", type=int, help="show at most this many samples (default 200)")
    parser.add_argument("--rgb", help="a prediction's input image (predictions do not keep it)")
    parser.add_argument("--depth", help="a prediction's input depth map")
    parser.add_argument("--depth-unit", help="unit of --depth: m, mm, 0.1mm, cm or metres per unit")
    parser.add_argument("--K", dest="intrinsics", help="a prediction's intrinsics JSON")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    from tracegen.errors import InputError
    from tracegen.view import ViewConfig, load_items, save_view, serve_view

    config = ViewConfig()
    if args.limit is not None:
        if args.limit < 1:
            raise InputError(f"--limit: expected >= 1, got {args.limit}")
        config = dataclasses.replace(config, max_samples=args.limit)
    items = load_items(args.source, config, args.rgb, args.depth, args.depth_unit, args.intrinsics)
    if args.out:
        path = save_view(items, args.out, config)
        print(f"wrote {path} ({len(items)} sample(s)); open it with: rerun {path}")
        return 0
    if args.serve:
        server = serve_view(items, config, grpc_port=args.grpc_port, web_port=args.port)
        print(f"serving {len(items)} sample(s): open {server.url}  (Ctrl-C stops)", flush=True)
        while True:
            time.sleep(3600)
    from tracegen.view import spawn_view

    spawn_view(items, config)
    print(f"sent {len(items)} sample(s) to the Rerun viewer")
    return 0
