"""Errors of msg_bridge: one base class, as in mcap's exceptions module."""
from __future__ import annotations


class BridgeError(ValueError):
    """Base of every error msg_bridge raises."""


class ContractError(BridgeError):
    """A message that does not follow the topic contract (the README's topic table).

    ``reason`` is a short stable key (``wrong_length``, ``non_finite``, ``bad_id``, ``wrong_labels``,
    ``bad_layout``, ``bad_event``) that nodes use as the name of their rejection counter.
    """

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class BagError(BridgeError):
    """A bag that cannot be written or read as asked: the message names the file and what was expected."""
