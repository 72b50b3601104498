"""The ``pipeline`` command line."""
from __future__ import annotations

import argparse
import os
import shlex
import sys
import tempfile
from pathlib import Path

import yaml

from .config import apply_dds_profile, apply_env, build_processes, default_config, load_config
from .errors import ConfigError
from .output import say
from .supervisor import EXIT_CONFIG, EXIT_OK, run

__all__ = ["build_parser", "main"]

DESCRIPTION = ("pipeline: start the bag replay and the perception nodes as separate processes from ONE YAML "
               "file - what a launch file would do (the `launch` package is not available here).")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pipeline", description=DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Exit codes: 0 done, 1 a process died/failed, 2 config error, "
                                       "130 SIGINT, 143 SIGTERM.")
    p.add_argument("-c", "--config", type=Path, default=None,
                   help="pipeline YAML (default: the package's config/pipeline.yaml)")
    p.add_argument("--bag", default=None, help="override pipeline.replay.bag")
    p.add_argument("--rate", type=float, default=None, help="override pipeline.replay.rate (0 = max rate)")
    p.add_argument("--record", metavar="OUTPUT", default=None, help="record to OUTPUT (enables pipeline.record)")
    p.add_argument("--record-topics", nargs="+", default=None, metavar="T", help="override pipeline.record.topics")
    p.add_argument("--no-record", action="store_true", help="do not record, whatever the YAML says")
    p.add_argument("--disable", nargs="+", default=None, metavar="NAME", help="do not start these nodes")
    p.add_argument("--grace-period", type=float, default=None, help="override pipeline.grace_period (s)")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    opts = build_parser().parse_args(argv)
    cfg_path = opts.config or default_config()
    tmp = None
    try:
        doc = load_config(cfg_path)
        params = doc.get("parameters") or {}
        if params:
            tmp = tempfile.NamedTemporaryFile("w", prefix="cmlf_pipeline_params_", suffix=".yaml", delete=False)
            yaml.safe_dump(params, tmp, sort_keys=False)
            tmp.close()
        procs, settings = build_processes(doc, tmp.name if tmp else None, opts)
    except ConfigError as exc:
        print(f"[pipeline] config error: {exc}", file=sys.stderr)
        if tmp is not None:
            os.unlink(tmp.name)
        return EXIT_CONFIG
    try:
        say(f"config {cfg_path}")
        if opts.dry_run:
            for p in procs:
                print(f"{p.name}: {shlex.join(p.command)}")
            return EXIT_OK
        apply_dds_profile(doc)
        apply_env(doc)
        return run(procs, settings)
    finally:
        if tmp is not None:
            os.unlink(tmp.name)
