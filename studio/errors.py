"""Errors a user can cause. Each carries a message that names the problem and the fix.

The CLI prints ``str(error)`` on one line and exits non-zero; the API turns them into a 4xx.
"""

from __future__ import annotations


class StudioError(Exception):
    """Base class of every error caused by input (files, parameters), never by a bug."""


class BundleError(StudioError):
    """A demonstration bundle is missing, malformed or inconsistent.

    ``problems`` lists every defect found, each naming the file and the fix.
    """

    def __init__(self, problems: list[str] | str):
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("; ".join(self.problems))


class RecordingError(StudioError):
    """A ROS bag or MCAP recording cannot be converted into a bundle."""


class SettingsError(StudioError):
    """A parameter is outside its meaningful range."""


class SessionError(StudioError):
    """A session operation cannot be done (the message says why and what to do)."""
