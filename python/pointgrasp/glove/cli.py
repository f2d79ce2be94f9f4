"""``pointgrasp glove-sim``: serve a simulated glove on a pseudo-terminal.

``add_parser(subparsers)`` registers the subcommand on the main CLI's argparse subparsers;
``main(argv)`` runs it standalone (``python -m pointgrasp.glove.cli``). The simulator prints
``glove-sim listening on /dev/pts/N`` (and the symlink, if ``--link`` is given), then runs
until interrupted (Ctrl-C / SIGTERM) or for ``--duration-s``. Point the driver, or any
serial tool, at the printed path.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from pointgrasp.glove.protocol import GloveError
from pointgrasp.glove.sim import PtySimulator, SimConfig, SimEvent, SimulatedGlove

__all__ = ["add_parser", "main", "run_glove_sim"]


def _probability(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"probability must be in [0, 1], got {text}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _seconds(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 0, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _unit_or_none(text: str) -> float | None:
    if text.lower() == "none":
        return None
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(
            f"contact position must be in [0, 1] or 'none', got {text}"
        )
    return value


def add_parser(subparsers: Any) -> None:
    """Register ``glove-sim`` on an ``argparse`` subparsers object (from add_subparsers())."""
    defaults = SimConfig()
    parser = subparsers.add_parser(
        "glove-sim",
        help="serve a simulated glove on a pseudo-terminal",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--watchdog-ms",
        type=int,
        default=round(defaults.watchdog_s * 1000),
        help="host watchdog: cut motor power after this long without a valid host frame",
    )
    parser.add_argument(
        "--close-timeout-ms",
        type=int,
        default=round(defaults.max_close_time_s * 1000),
        help="CLOSE_TIMEOUT fault if closing takes longer",
    )
    parser.add_argument(
        "--status-hz", type=_positive, default=1.0 / defaults.status_period_s, help="STATUS rate"
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=defaults.speed_limit_per_s,
        help="motor speed limit, normalised positions per second",
    )
    parser.add_argument(
        "--contact",
        type=_unit_or_none,
        default=defaults.contact_position,
        help="flexion position where the fingers touch the object, or 'none' for an empty hand",
    )
    parser.add_argument(
        "--boot-ms",
        type=_non_negative_int,
        default=round(defaults.boot_time_s * 1000),
        help="boot time",
    )
    parser.add_argument(
        "--link",
        type=Path,
        default=None,
        help="also create this symlink to the pty (re-pointed if the sim re-creates it)",
    )
    parser.add_argument(
        "--corrupt",
        type=_probability,
        default=0.0,
        help="probability of corrupting each byte, in both directions",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the corruption RNG")
    parser.add_argument(
        "--duration-s",
        type=_seconds,
        default=None,
        help="exit after this long (default: run on)",
    )
    parser.add_argument(
        "--quiet", action="store_true", help="do not print the glove's state changes"
    )
    parser.set_defaults(func=run_glove_sim)


def run_glove_sim(args: argparse.Namespace) -> int:
    """Handler of ``glove-sim``; returns the process exit code."""
    try:
        config = SimConfig(
            watchdog_s=args.watchdog_ms / 1000,
            max_close_time_s=args.close_timeout_ms / 1000,
            status_period_s=1.0 / args.status_hz,
            speed_limit_per_s=args.speed,
            contact_position=args.contact,
            boot_time_s=args.boot_ms / 1000,
        )
    except (ValueError, ZeroDivisionError) as exc:
        print(f"glove-sim: bad configuration: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, on_signal)

    start_s = time.monotonic()
    # The "listening on" line must come first (scripts parse it): hold events until then.
    held: list[SimEvent] = []
    held_lock = threading.Lock()
    ready = False

    def print_event(event: SimEvent) -> None:
        with held_lock:
            if not ready:
                held.append(event)
                return
        print(f"{event.time_s - start_s:9.3f} {event.kind:<15} {event.detail}", flush=True)

    glove = SimulatedGlove(config, on_event=None if args.quiet else print_event)
    try:
        with PtySimulator(
            glove, link_path=args.link, corrupt_probability=args.corrupt, seed=args.seed
        ) as sim:
            print(f"glove-sim listening on {sim.device_path}", flush=True)
            if args.link is not None:
                print(f"glove-sim link {args.link} -> {sim.device_path}", flush=True)
            with held_lock:
                ready = True
                backlog = list(held)
            for event in backlog:
                print_event(event)
            timeout_s = None if args.duration_s is None else max(0.0, args.duration_s)
            # Event.wait returns early on SIGTERM; KeyboardInterrupt ends it on Ctrl-C.
            stop.wait(timeout_s)
    except KeyboardInterrupt:
        pass
    except (OSError, GloveError) as exc:
        print(f"glove-sim: {exc}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point: ``python -m pointgrasp.glove.cli glove-sim [options]``."""
    parser = argparse.ArgumentParser(prog="pointgrasp-glove")
    subparsers = parser.add_subparsers(dest="command", required=True)
    add_parser(subparsers)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
