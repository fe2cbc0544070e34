"""Status messages that fit: they quote what the caller sent, so they are clipped before they travel."""

from __future__ import annotations

MAX_MESSAGE_CHARS = 1000


def clip_message(text: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    """A status message cut to ``limit`` characters: messages quote what the caller sent, and gRPC
    refuses metadata (where the message travels) beyond a few kilobytes, which would replace the
    real status with RESOURCE_EXHAUSTED."""
    if len(text) <= limit:
        return text
    return f"{text[: limit - 40]}... [{len(text) - limit + 40} more characters]"
