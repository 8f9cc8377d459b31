"""``eigenservo serve``: open the browser viewer (viser) on the default scene.

    eigenservo serve                       # http://127.0.0.1:8080, scene pcb
    eigenservo serve --scene socket --port 8081
    eigenservo serve --run examples/quick.toml   # browsers watch a scripted run
    eigenservo serve --host 0.0.0.0              # on the network: opens with a token

Binds the loopback address unless ``--host`` says otherwise. Pages from other
origins are refused (``--allow-origin URL`` lets one in); beyond loopback
every connection needs the token printed in the URL (:mod:`app.gui.access`).
Models and uploaded meshes are read and written only in ``--files DIR``
(:mod:`app.gui.files`).
"""

from __future__ import annotations

import argparse
import ipaddress
import sys
import threading
from pathlib import Path

from .access import AccessPolicy, is_loopback
from .files import DEFAULT_FOLDER, MODEL_SUFFIXES, FilesFolder

__all__ = ["access_policy", "add_arguments", "run"]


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
        "--robot",
        default="scara",
        help="the arm carrying the camera at start: scara or arm6 (default scara)",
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
        "--model",
        default="eigenservo-model.npz",
        help="default model file name for Save / Load (a name in --files)",
    )
    parser.add_argument(
        "--files",
        metavar="DIR",
        default=None,
        help="the one folder the viewer reads and writes: models, uploaded meshes "
        "(default ./eigenservo-files)",
    )
    parser.add_argument(
        "--allow-origin",
        metavar="URL",
        action="append",
        default=[],
        help="also accept pages from this origin (http://host:port; repeatable)",
    )
    parser.add_argument(
        "--token",
        default=None,
        help="the token browsers must present (default: generated when --host is not loopback)",
    )
    parser.add_argument(
        "--no-token",
        action="store_true",
        help="no token even beyond loopback (anyone who reaches the port drives the viewer)",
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
    if args.robot not in rig.ROBOTS:
        raise ValueError(f"unknown robot {args.robot!r} (choose one of {', '.join(rig.ROBOTS)})")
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


def access_policy(args: argparse.Namespace) -> AccessPolicy:
    """The origin and token policy of these arguments (raises ValueError for bad ones)."""
    return AccessPolicy.for_host(
        args.host,
        token=args.token,
        no_token=args.no_token,
        allow_origins=tuple(args.allow_origin),
    )


def run(args: argparse.Namespace) -> int:
    """Start the viewer and serve until interrupted (Ctrl-C)."""
    _validate(args)
    from .app import App, GuiOptions

    policy = access_policy(args)
    folder = FilesFolder.at(args.files if args.files is not None else DEFAULT_FOLDER)
    folder.check_name(args.model, suffixes=MODEL_SUFFIXES)
    if args.no_token and not is_loopback(args.host):
        print(
            f"warning: --no-token on {args.host}: anyone who can reach port {args.port} "
            "can drive the viewer (and a robot behind it)",
            file=sys.stderr,
        )

    options = GuiOptions(
        scene=args.scene,
        robot=args.robot,
        grid=args.grid,
        window_px=args.window,
        dims=args.dims,
        trials=args.trials,
        workers=args.workers,
        model_path=args.model,
        files_dir=str(folder.root),
        seed=args.seed,
    )
    try:
        app = App(options, host=args.host, port=args.port, access=policy, verbose=False)
    except OSError as exc:
        raise ValueError(f"cannot listen on {args.host}:{args.port}: {exc}") from exc
    try:
        print(
            f"eigenservo viewer: {policy.url(args.host, app.port)}  (Ctrl-C to stop); "
            f"files in {folder.root}",
            file=sys.stderr,
        )
        if args.run is not None:
            app.wait_idle(120.0)
            app.play_script(args.run)
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        app.stop(wait_s=3.0)
    return 0
