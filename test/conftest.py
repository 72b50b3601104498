"""Shared pytest set-up: tests import cmlf_ros from the working tree (src/), and
subprocess-based tests use the installed workspace (make test bootstraps first)."""
from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "src" / "cmlf_ros"
if str(SRC) not in sys.path:
    sys.path.insert(0, str(SRC))

# Each test session gets its own DDS domain so parallel runs on one machine don't cross-talk.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
