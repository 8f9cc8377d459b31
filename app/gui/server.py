"""``eigenservo serve``: open the browser viewer (viser) on the default scene.

    eigenservo serve                       # http://127.0.0.1:8080, scene pcb
    eigenservo serve --scene socket --port 8081
    eigenservo serve --run examples/quick.toml   # browsers watch a scripted run

Binds the loopback address unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import ipaddress
import sys
import threading
from pathlib import Path

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``eigenservo serve``."""
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1; 0.0.0.0 to share on the network)",
    )
    parser.add_argument("--port", type=int, default=8080, help="TCP port (default 8080)")
    parser.add_argument(
        "--scene",
        default="pcb",
        help="scene loaded at start: pcb, hole-slot or socket (default pcb)",
    )
    parser.add_argument(
        "--grid",
        type=int,
        default=None,
        help="learning samples per DOF (default: the scene's paper value)",
    )
    parser.add_argument(
        "--window",
        type=int,
        default=None,
        help="window side in pixels (default: the scene's paper value)",
    )
    parser.add_argument(
        "--dims",
        type=int,
        default=None,
        help="eigenspace dimension (default: the scene's paper value)",
    )
    parser.add_argument(
        "--trials", type=int, default=1000, help="trials of the batch button (default 1000)"
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes for acquisition and trials (default: all cores)",
    )
    parser.add_argument(
        "--model", default="eigenservo-model.npz", help="default model file for Save / Load"
    )
    parser.add_argument(
        "--run",
        metavar="EXPERIMENT.toml",
        default=None,
        help="play this scripted run in the viewer",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of displacements and sensor noise"
    )


def _validate(args: argparse.Namespace) -> None:
    import rig

    if args.scene not in rig.SCENES:
        raise ValueError(f"unknown scene {args.scene!r} (choose one of {', '.join(rig.SCENES)})")
    if not 0 < args.port < 65536:
        raise ValueError(f"--port {args.port} is not a TCP port (1..65535)")
    if args.host not in ("localhost",):
        try:
            ipaddress.ip_address(args.host)
        except ValueError as exc:
            raise ValueError(f"--host {args.host!r} is not an IP address") from exc
    if args.run is not None and not Path(args.run).is_file():
        raise FileNotFoundError(f"--run {args.run!r}: no such file")
    for name in ("grid", "window", "dims", "trials", "workers"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ValueError(f"--{name} must be a positive integer, not {v}")


def run(args: argparse.Namespace) -> int:
    """Start the viewer and serve until interrupted (Ctrl-C)."""
    _validate(args)
    from .app import App, GuiOptions

    options = GuiOptions(
        scene=args.scene,
        grid=args.grid,
        window_px=args.window,
        dims=args.dims,
        trials=args.trials,
        workers=args.workers,
        model_path=args.model,
        seed=args.seed,
    )
    try:
        app = App(options, host=args.host, port=args.port, verbose=False)
    except OSError as exc:
        raise ValueError(f"cannot listen on {args.host}:{args.port}: {exc}") from exc
    try:
        print(
            f"eigenservo viewer: http://{args.host}:{app.port}  (Ctrl-C to stop)", file=sys.stderr
        )
        if args.run is not None:
            app.wait_idle(120.0)
            app.play_script(args.run)
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0
