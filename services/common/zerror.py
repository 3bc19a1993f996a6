"""Zenoh's error messages as a user may read them.

zenoh-python's ``ZError`` text ends each cause with the Rust source line that raised it
(``... at /root/.cargo/git/checkouts/zenoh-.../src/net/runtime/orchestrator.rs:447.``): noise to an
operator, and a leak of the build machine's paths. Every place where a Zenoh message reaches a
user (the CLI, service logs, error replies) passes it through :func:`zenoh_message`.
"""
from __future__ import annotations

import re

#: `` at <path>.rs:<line>[:<column>]`` with its trailing full stop; the path has no spaces.
_RUST_LOCATION = re.compile(r"[ \t]+at[ \t]+\S+?\.rs:\d+(?::\d+)?\.?")
_SPACES = re.compile(r"(?<=\S)[ \t]{2,}")   # inside a line: a traceback keeps its lines and indents


def zenoh_message(error: BaseException | str) -> str:
    """The message of a Zenoh error (or any text, a traceback too) without Rust source locations."""
    lines = (_SPACES.sub(" ", _RUST_LOCATION.sub("", line)).rstrip() for line in str(error).splitlines())
    return "\n".join(lines).strip()
