"""One colour source at a time for the mask projector (raw ``Image`` or ``CompressedImage``).

A camera driver may publish both (realsense-ros with image_transport's compressed plugin).
Both in one frame buffer would store every frame twice, and which copy a step used would
depend on arrival order. ``color_source``: ``raw`` or ``compressed`` subscribes to that topic
only and warns once a second time it sees a publisher on the other; ``auto`` (the default)
subscribes to both and keeps the first that delivers a frame, ignoring (counting, warning
about) frames of the other. The offline reader uses raw when a bag holds both.
"""
from __future__ import annotations

from rclpy.node import Node

MODES = ("auto", "raw", "compressed")


class ColorSource:
    """Which colour source the node uses; :meth:`accept` for each arriving frame."""

    def __init__(self, node: Node, mode: str, topics: dict[str, str], diag, warn):
        if mode not in MODES:
            raise ValueError(f"color_source {mode!r}: expected one of {', '.join(MODES)}")
        self.node, self.mode, self.topics, self.diag, self.warn = node, mode, dict(topics), diag, warn
        self.chosen: str | None = None if mode == "auto" else mode
        self._told = False
        if mode != "auto":
            node.create_timer(1.0, self.check_graph)

    def subscribes(self, source: str) -> bool:
        """Whether the node subscribes to `source` ("raw" / "compressed") at all."""
        return self.mode in ("auto", source)

    def accept(self, source: str) -> bool:
        """True to use this frame of `source`; False (counted as ``color_ignored``) when the
        node already uses the other source."""
        if self.chosen is None:
            self.chosen = source
            self.node.get_logger().info(f"color from {self.topics[source]} ({source}); frames on the other "
                                        f"color topic will be ignored (color_source: auto)")
        if source == self.chosen:
            return True
        self.diag.inc("color_ignored")
        self.warn.warn("color_both", f"color frames arrive on both {self.topics['raw']} and "
                                     f"{self.topics['compressed']}: using {self.chosen}, ignoring {source} "
                                     f"(set color_source to choose; publish one to save bandwidth)")
        return False

    def check_graph(self) -> None:
        other = "compressed" if self.chosen == "raw" else "raw"
        if not self._told and self.node.count_publishers(self.topics[other]) > 0:
            self._told = True
            self.warn.warn("color_both", f"{self.topics[other]} is published too; color_source: {self.chosen} "
                                         f"uses {self.topics[self.chosen]} only")
