"""Domain errors of the hardware package: what was sent and what came back is in the message."""

from __future__ import annotations


class RotatorError(RuntimeError):
    """A rotator refused a command or could not be reached."""


class RotatorTimeoutError(RotatorError, TimeoutError):
    """No (complete) reply within the driver's timeout."""


class ProtocolError(RotatorError):
    """A reply that does not parse, or an error reply (``RPRT -n``, ``?>``)."""

    def __init__(self, message: str, *, sent: bytes = b"", received: bytes = b""):
        super().__init__(f"{message} (sent {sent!r}, received {received!r})")
        self.sent = sent
        self.received = received


class ConnectionLostError(RotatorError, ConnectionError):
    """The transport closed under us (peer gone, cable out)."""
