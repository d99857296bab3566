#!/usr/bin/env python3
"""Wait until a Ray cluster offers enough GPUs (installed in the images as /usr/local/bin/d2c-wait-for-ray).

The orchestrator's RayTrainerPool sizes itself from the cluster's resources once, when it starts,
and fails when GPU actors are asked for and the cluster has none yet. Containers start in any order,
so the orchestrator's entrypoint runs this first (D2C_WAIT_FOR_GPUS=N): it connects to RAY_ADDRESS
as a driver, polls the cluster's GPU count, and exits 0 once there are N or more, 1 on timeout.
Usable by hand too: `d2c-wait-for-ray --address ray-head:6379 --gpus 8 --timeout 900`.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="d2c-wait-for-ray", description=__doc__.splitlines()[0])
    p.add_argument("--address", default=os.environ.get("RAY_ADDRESS"),
                   help="the cluster's GCS address HOST:PORT [RAY_ADDRESS]")
    p.add_argument("--gpus", type=float, required=True, help="wait for at least this many GPUs")
    p.add_argument("--timeout", type=float, default=600.0, help="give up after this many seconds (default 600)")
    p.add_argument("--interval", type=float, default=2.0, help="seconds between polls (default 2)")
    args = p.parse_args(argv)
    if not args.address:
        p.error("--address or RAY_ADDRESS is required")
    host, sep, port = args.address.rpartition(":")
    if "://" in args.address or not sep or not host or not port.isdigit():
        p.error(f"--address {args.address!r} must be the GCS address HOST:PORT, e.g. ray-head:6379")
    if args.gpus < 0 or args.timeout <= 0 or args.interval <= 0:
        p.error("--gpus must be >= 0, --timeout and --interval > 0")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    started = time.monotonic()
    deadline = started + args.timeout
    # ray.init retries an unreachable GCS for minutes without raising: first wait for its port.
    host, _, port = args.address.rpartition(":")
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=min(5.0, args.interval + 1)):
                break
        except OSError as exc:
            if time.monotonic() >= deadline:
                print(f"d2c-wait-for-ray: nothing answered at {args.address} within {args.timeout:g} s ({exc}); "
                      "is the Ray head running?", file=sys.stderr)
                return 1
            time.sleep(args.interval)
    import ray

    ray.init(address=args.address, logging_level="ERROR", log_to_driver=False)
    try:
        while True:
            gpus = float(ray.cluster_resources().get("GPU", 0.0))
            if gpus >= args.gpus:
                print(f"d2c-wait-for-ray: {gpus:g} GPUs at {args.address} after {time.monotonic() - started:.0f} s",
                      file=sys.stderr)
                return 0
            if time.monotonic() >= deadline:
                print(f"d2c-wait-for-ray: {gpus:g} of {args.gpus:g} GPUs at {args.address} after {args.timeout:g} s; "
                      "are the GPU workers running and pointed at this address?", file=sys.stderr)
                return 1
            time.sleep(args.interval)
    finally:
        ray.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
