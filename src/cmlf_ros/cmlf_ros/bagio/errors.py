"""Errors of the bag readers, and the exit codes the command-line tools give for them.

Every error raised while opening or reading a bag derives from :class:`BagError`; every
problem with what an episode bag holds derives from :class:`EpisodeBagError`. Messages
name the file and say what was wrong, so a tool prints ``prog: error: <message>`` and
exits with :func:`exit_code` (the replay's codes: 3 not found, 4 unreadable, damaged or
an incomplete episode).
"""
from __future__ import annotations

__all__ = [
    "EXIT_BAG_NOT_FOUND",
    "EXIT_BAG_UNUSABLE",
    "BagCorruptError",
    "BagError",
    "BagFormatError",
    "BagNotFoundError",
    "EpisodeBagError",
    "EpisodeIncompleteError",
    "exit_code",
]

EXIT_BAG_NOT_FOUND = 3
EXIT_BAG_UNUSABLE = 4


class BagError(Exception):
    """Base class of every error raised while opening or reading a bag."""


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag path does not exist."""


class BagFormatError(BagError):
    """The path exists but is not a bag in a format we can read."""


class BagCorruptError(BagError):
    """The bag is damaged and none of it could be read."""


class EpisodeBagError(ValueError):
    """The bag lacks a topic an episode needs, or a message cannot be interpreted."""


class EpisodeIncompleteError(EpisodeBagError):
    """The readable part of the bag ends before its episode does."""


def exit_code(exc: BaseException) -> int:
    """The exit code a tool gives for a bag problem: 3 when the bag does not exist, 4 for
    everything else (unreadable, damaged, not an episode, incomplete episode)."""
    return EXIT_BAG_NOT_FOUND if isinstance(exc, BagNotFoundError) else EXIT_BAG_UNUSABLE
