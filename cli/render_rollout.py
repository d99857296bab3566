"""`d2c render-rollout`: a stored candidate's evaluation rollout as rollout.mp4 + a looping rollout.webp."""

from __future__ import annotations

import sys
from pathlib import Path

from cli.main import UsageError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render-rollout", help="render a trained candidate's evaluation episode to an mp4 and a looping WebP",
        description="Renders rollout.npz + design.xml of a candidate's artifact folder with MuJoCo's offscreen "
                    "renderer (MUJOCO_GL=egl or osmesa) and writes rollout.mp4, rollout.webp and video.json.")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--artifact-dir", metavar="DIR", help="a candidate's artifact folder (holds rollout.npz)")
    which.add_argument("--run", metavar="ID", help="a stored run; give the candidate with --candidate")
    p.add_argument("--candidate", metavar="ID", help="the candidate of --run")
    p.add_argument("--db", metavar="URL|PATH", help="the run database (`d2c run`'s OUT/d2c.sqlite, the service's, "
                                                    "or a postgresql+psycopg:// URL); default: the service's")
    p.add_argument("--out", metavar="DIR", help="where to write the files (default: the artifact folder)")
    p.add_argument("--width", type=int, default=320, help="video width in pixels (default 320)")
    p.add_argument("--height", type=int, default=240, help="video height in pixels (default 240)")
    p.add_argument("--max-frames", type=int, default=200,
                   help="longest video in frames; a longer episode is sampled down (default 200)")
    p.set_defaults(handler=run)


def _artifact_dir(args) -> Path:
    from services.orchestrator.reports.run_data import ReportDataError, load_run, open_source

    if not args.candidate:
        raise UsageError("--run needs --candidate ID (the candidate whose rollout to render)")
    if args.db is None:
        from services.orchestrator.settings import OrchestratorSettings

        args.db = OrchestratorSettings().resolved_database_url
    try:
        source = open_source(args.db)
    except ReportDataError as exc:
        raise UsageError(str(exc)) from None
    try:
        data = load_run(source, args.run)
    except ReportDataError as exc:
        raise UsageError(str(exc)) from None
    finally:
        source.close()
    candidate = next((c for c in data.outcome.archive if c.candidate_id == args.candidate), None)
    if candidate is None:
        known = ", ".join(c.candidate_id for c in data.outcome.archive) or "none"
        raise UsageError(f"run {args.run!r} has no candidate {args.candidate!r}; its candidates: {known}")
    folder = data.artifact_dir(candidate)
    if folder is None:
        raise UsageError(f"candidate {args.candidate!r} has no artifact folder on this machine (recorded: "
                         f"{candidate.artifact_dir or 'none'}; state {candidate.state.value})")
    return folder


def run(args) -> int:
    for flag, value in (("--width", args.width), ("--height", args.height)):
        if not 16 <= value <= 4096:
            raise UsageError(f"{flag} {value} is out of range: it must be between 16 and 4096 pixels")
    if args.max_frames < 1:
        raise UsageError(f"--max-frames {args.max_frames} must be at least 1")
    if args.candidate and not args.run:
        raise UsageError("--candidate goes with --run (or give the folder with --artifact-dir)")
    folder = Path(args.artifact_dir) if args.artifact_dir else _artifact_dir(args)
    if not folder.is_dir():
        raise UsageError(f"--artifact-dir {str(folder)!r} is not a folder")
    from services.trainer_worker.rollout_video import render_candidate_video

    status = render_candidate_video(folder, out_dir=args.out, width=args.width, height=args.height,
                                    max_frames=args.max_frames)
    out = Path(args.out) if args.out else folder
    if not status.ok:
        print(f"d2c render-rollout: no video for {folder}: {status.error}", file=sys.stderr)
        return 2
    print(f"video: {out / status.video} ({status.frames} frames, {status.width}x{status.height}, "
          f"{status.fps:g} fps, {status.frames / status.fps:.1f} s; rendered in {status.render_s:.1f} s)")
    print(f"thumbnail: {out / status.thumbnail}")
    return 0
