"""The live meshcat view: meshcat's server on 127.0.0.1 and the ``unicve-sim view`` command.

The scene itself (geometry from MuJoCo, per-frame updates, the commands) is
:mod:`unicve_sim.render.scene`, which the HTML replay (:mod:`unicve_sim.render.replay`) shares. The
server is meshcat's own ZMQ/websocket bridge, started in a subprocess bound to 127.0.0.1 only (web
and ZMQ ports both).
"""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Self

import numpy as np

from unicve_sim.render.scene import ViewConfig, import_meshcat, run_view


class LocalMeshcatServer:
    """meshcat's ZMQ/websocket bridge in a subprocess, listening on 127.0.0.1 only."""

    def __init__(self, timeout_s: float = 30.0):
        self.proc = subprocess.Popen([sys.executable, "-u", "-m", "unicve_sim.render.meshcat_view", "--serve"],
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.zmq_url = self.web_url = None
        t0 = time.monotonic()
        while self.web_url is None:
            line = self.proc.stdout.readline()
            if not line:
                if self.proc.poll() is not None or time.monotonic() - t0 > timeout_s:
                    self.close()
                    raise RuntimeError("the meshcat server did not start (no URL printed)")
                continue
            if line.startswith("zmq_url="):
                self.zmq_url = line.strip().split("=", 1)[1]
            elif line.startswith("web_url="):
                self.web_url = line.strip().split("=", 1)[1]
        for url in (self.zmq_url, self.web_url):
            if "127.0.0.1" not in url:
                self.close()
                raise RuntimeError(f"meshcat server is not bound to 127.0.0.1: {url}")

    def window(self):
        """A meshcat ``ViewerWindow`` connected to this server (its ``send`` takes meshcat commands)."""
        import contextlib
        import io

        import_meshcat()
        from meshcat.visualizer import ViewerWindow

        with contextlib.redirect_stdout(io.StringIO()):  # it prints the URL, which the caller prints itself
            return ViewerWindow(zmq_url=self.zmq_url, start_server=False, server_args=[])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _serve() -> None:
    """Run meshcat's bridge with both its web server and its ZMQ socket on 127.0.0.1."""
    import_meshcat()
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class LocalBridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen
            # meshcat's bridge listens on every interface by default; this view is local only.
            app.listen = lambda port, **kw: listen(port, address="127.0.0.1", **kw)
            return app

    bridge = LocalBridge(host="127.0.0.1")
    print(f"zmq_url={bridge.zmq_url}")
    print(f"web_url={bridge.web_url}")
    try:
        bridge.run()
    except KeyboardInterrupt:  # Ctrl-C is how the user ends the server: a normal exit
        return


def live_wanted(args) -> bool:
    """Whether ``view`` serves the live view: with ``--live``, or when no ``--html`` page was asked for."""
    if args.live and args.no_live:
        raise ValueError("--live and --no-live contradict each other")
    if args.no_live and not args.html:
        raise ValueError("--no-live needs --html (there would be nothing to show)")
    return bool(args.live or not args.html)


def main_view(args) -> int:
    """``unicve-sim view TASK``: the live meshcat view (127.0.0.1) and/or an HTML replay.

    ``--html PATH`` alone writes the page and returns; the live server runs with ``--live`` or when
    no page is asked for, and then holds the finished view until Ctrl-C (unless ``--no-hold``).
    """
    import tasks
    from agents.drivers import make_driver
    from unicve_sim.render.replay import ReplayRecorder

    live_view = live_wanted(args)
    driver = make_driver(args.driver)  # an unknown driver fails before the town is compiled
    env = tasks.load(args.task, seed=args.seed)
    config = ViewConfig(lidar=not args.no_lidar)
    replay = ReplayRecorder(fps=10, lidar_every=args.html_lidar_every) if args.html else None
    server = None
    live = None
    try:
        if live_view:
            server = LocalMeshcatServer()
            live = server.window()
            print(f"meshcat view: {server.web_url}", flush=True)
            if args.wait:
                print("waiting for a browser to connect ...", flush=True)
                live.wait()
        out = run_view(env, driver, live=live, replay=replay, config=config, max_steps=args.max_steps,
                       realtime=not args.fast and live is not None, lidar_seed=args.seed,
                       progress=not args.no_progress)
        r = out["record"].result
        build = np.mean(out["build_ms"]) if out["build_ms"] else 0.0
        send = np.mean(out["send_ms"]) if out["send_ms"] else 0.0
        print(f"{out['steps']} steps, RC {r.route_completion:.1f}%, DS {r.driving_score:.1f}; "
              f"frame update {build:.1f} ms to build, {send:.1f} ms to send")
        if replay is not None:
            path = replay.write(args.html)
            print(f"wrote {path}")
        if server is not None and not args.no_hold:
            print(f"episode finished; the view stays at {server.web_url} until Ctrl-C", flush=True)
            try:
                while server.proc.poll() is None:
                    time.sleep(0.5)
            except KeyboardInterrupt:  # Ctrl-C ends the hold; the finally below stops the server
                print("stopped", flush=True)
    finally:
        if server is not None:
            server.close()
    return 0


def add_view_arguments(p, drivers: str = "") -> None:
    """The ``view`` subcommand's arguments (``drivers``: the valid driver names, for the help)."""
    p.add_argument("task", help="the task to drive (`unicve-sim list` names them)")
    p.add_argument("--driver", default="pure_pursuit",
                   help=f"who drives{': ' + drivers if drivers else ''} (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="the episode's seed (the task's seeded draws and the LiDAR noise; default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many 0.1 s control steps (default: when the episode ends)")
    p.add_argument("--html", metavar="PATH",
                   help="write a self-contained HTML replay of the episode here and exit (add --live to also "
                        "watch it live; default: no page)")
    p.add_argument("--html-lidar-every", type=int, default=10, metavar="N",
                   help="a LiDAR snapshot every N steps in the HTML replay, 0 for none (default: %(default)s)")
    p.add_argument("--live", action="store_true",
                   help="serve the live meshcat view on 127.0.0.1 (the default without --html)")
    p.add_argument("--no-live", action="store_true",
                   help="no live view: the default with --html already (kept for old command lines)")
    p.add_argument("--no-lidar", action="store_true", help="do not cast or show LiDAR points (default: shown)")
    p.add_argument("--wait", action="store_true",
                   help="live view: wait for a browser to connect before driving (default: drive at once)")
    p.add_argument("--fast", action="store_true",
                   help="live view: drive as fast as the machine can (default: paced at simulated time)")
    p.add_argument("--no-hold", action="store_true",
                   help="live view: stop the server when the episode ends (default: hold it until Ctrl-C)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (default: the episode's route completion, speed and ETA on stderr)")


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        _serve()
    else:
        print("usage: python -m unicve_sim.render.meshcat_view --serve", file=sys.stderr)
        sys.exit(2)


__all__ = ["LocalMeshcatServer", "add_view_arguments", "live_wanted", "main_view"]
