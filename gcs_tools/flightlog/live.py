"""The live flight in Foxglove: a Foxglove WebSocket server (foxglove-sdk, subprotocol
``foxglove.sdk.v1``) serving one vehicle's channels while the logger writes them (docs/logging.md).

One ``LiveView`` per followed vehicle, for the logger's lifetime: its channels outlive log-file
rotations. It carries what a person watches — ``/pose``, ``/tf``, the paths, ``/scene`` (the
airframe and the mission's waypoints), ``/controller`` (tracking error, attitude, inputs,
observer estimates), ``/truth``, telemetry and the ground link's decoded MAVLink — and leaves
out the raw frames and the hil link's 250 Hz decoded frames, which stay in the file.

Never blocking: ``channel.log`` hands the message to the SDK's server, which queues up to
``backlog`` messages per client and drops the oldest when a client does not read; a client that
stalls therefore loses messages, never the logger's (or the vehicle's) time. The SDK does not
report those drops; the listener counts the subscriptions it does report.
"""

from __future__ import annotations

from typing import Any

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
BACKLOG = 1024  # messages queued per client before the oldest are dropped


def parse_endpoint(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); ValueError with the reason when it is not one."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--foxglove {text!r}: expected [HOST:]PORT") from None
    if not 0 < p < 65536:
        raise ValueError(f"--foxglove {text!r}: port out of range")
    return host or DEFAULT_HOST, p


class _Listener:
    """What the server reports that we keep: subscriptions made and ended."""

    def __init__(self) -> None:
        self.subscriptions = 0
        self.unsubscriptions = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.subscriptions += 1

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.unsubscriptions += 1


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` for one vehicle (``name`` shown to clients)."""

    def __init__(self, host: str, port: int, name: str) -> None:
        import foxglove

        self._fg = foxglove
        self._ctx = foxglove.Context()
        self.listener = _Listener()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx,
                                            server_listener=self.listener, message_backlog_size=BACKLOG)
        self.port = self.server.port
        self._channels: dict[str, Any] = {}

    def channel(self, topic: str, encoding: str, schema: Any, metadata: dict[str, str]) -> Any:
        """The live channel of ``topic`` (created on first use; the same one after a rotation)."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = self._ctx._create_channel(
                topic, message_encoding=encoding, schema=schema, metadata=metadata)
        return ch

    def close(self) -> None:
        try:
            self.server.stop()
        except Exception:  # stopping twice, or a server the SDK already shut down
            pass
