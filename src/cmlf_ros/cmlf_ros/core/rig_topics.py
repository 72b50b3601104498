"""Topic names of the drivers a lab runs, beside the suite's own (ROS-free).

realsense-ros 4.x with ``camera_namespace:=camera camera_name:=camera align_depth.enable:=true``
publishes under /camera/camera/; the suite's names are the simulator's (docs/design.md §3).
"""
from __future__ import annotations

from collections.abc import Mapping

# suite topic -> realsense-ros 4.x topic
REALSENSE_TOPICS: Mapping[str, str] = {
    "/camera/color/image_raw": "/camera/camera/color/image_raw",
    "/camera/color/image_raw/compressed": "/camera/camera/color/image_raw/compressed",
    "/camera/depth/image_raw": "/camera/camera/aligned_depth_to_color/image_raw",
    "/camera/color/camera_info": "/camera/camera/color/camera_info",
}


def camera_aliases(topics: set[str] | Mapping[str, object]) -> dict[str, str]:
    """{recorded topic: suite topic} for a bag recorded with realsense-ros names: each
    realsense topic present whose suite name is absent (a bag with the suite's names: {})."""
    return {rs: suite for suite, rs in REALSENSE_TOPICS.items() if rs in topics and suite not in topics}
