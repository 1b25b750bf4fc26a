"""The beat clock's OSC input (`midget live --clock-osc [HOST:]PORT`): an external clock and the keys.

A UDP server on its own thread turns each message into a beat clock command
(midget/audio/beatcontrol.py) and hands it to `on_command(kind, value)` (the live app's
engine, which stamps it with the audio clock); nothing else happens on that thread. The
address's last part names the command, whatever comes before it, so a Resolume, TouchDesigner
or controller patch can keep its own prefix (`/clock/bpm`, `/bpm`, `/deck1/beat`):

| address ends in | arguments | does |
| --- | --- | --- |
| `/bpm`, `/tempo` | float BPM | the external clock's tempo (Resolume's `/composition/tempocontroller/tempo` sends 0-1 for 20-500 BPM: a value of at most 1 is read so) |
| `/beat`, `/resync` | none, or a number (0 is ignored: a pulse going back down) | a beat now |
| `/tap` | none, or a number (0 ignored) | tap tempo, as the `t` key |
| `/nudge` | float seconds (negative: earlier) | move the beat |
| `/earlier`, `/later` | none, or a number (0 ignored) | move the beat 10 ms, as `,` and `.` |
| `/halve`, `/double`, `/lock`, `/reset` | none, or a number (0 ignored) | as `j`, `k`, `l`, `0` |

An external BPM and beats drive the clock alone (source "external") until `/reset`. A message
that is not understood or out of range is counted (`errors`, `last_error`) and dropped.
"""

from __future__ import annotations

import threading

from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

from midget.audio.beatcontrol import BUTTONS as CONTROL_BUTTONS
from midget.errors import MidgetError

RESOLUME_TEMPO = "/composition/tempocontroller/tempo"
RESOLUME_BPM_RANGE = (20.0, 500.0)   # what Resolume Arena's normalised tempo parameter spans
BUTTONS = {"beat": ("beat", None), "resync": ("beat", None), **CONTROL_BUTTONS}


def parse_listen(spec: str) -> tuple[str, int]:
    """'PORT' (all interfaces) or 'HOST:PORT' -> (host, port); one-line errors."""
    host, _, port = str(spec).rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise MidgetError(f"--clock-osc {spec!r}: expected PORT or HOST:PORT, e.g. 9000") from None
    if not 0 <= p <= 65535:            # 0: any free port (tests)
        raise MidgetError(f"--clock-osc {spec!r}: port must be 1 to 65535 (0: any free one)")
    return host or "0.0.0.0", p


def command_of(address: str, args: tuple) -> tuple[str, float | None] | None:
    """(kind, value) of one OSC message, or None when it asks for nothing (a button's release).
    Raises MidgetError for a message it does not understand."""
    name = address.rstrip("/").rpartition("/")[2].lower()
    nums = [a for a in args if isinstance(a, (int, float)) and not isinstance(a, bool)]
    if name in ("bpm", "tempo"):
        if not nums:
            raise MidgetError(f"{address}: needs the tempo as a number")
        bpm = float(nums[0])
        if address.lower() == RESOLUME_TEMPO and 0.0 <= bpm <= 1.0:
            lo, hi = RESOLUME_BPM_RANGE
            bpm = lo + bpm * (hi - lo)
        return "bpm", bpm
    if name == "nudge":
        if not nums:
            raise MidgetError(f"{address}: needs seconds as a number")
        return "nudge", float(nums[0])
    if name in BUTTONS:
        if nums and float(nums[0]) == 0.0:
            return None
        return BUTTONS[name]
    raise MidgetError(f"{address}: not a beat clock address")


class ClockOSC:
    """Listens on `listen` ([HOST:]PORT) until `close()`; each understood message calls
    `on_command(kind, value)`."""

    def __init__(self, listen: str, on_command):
        host, port = parse_listen(listen)
        self.on_command = on_command
        self.received = 0
        self.errors = 0
        self.last_error = ""
        dispatcher = Dispatcher()
        dispatcher.set_default_handler(self._message)
        try:
            self._server = BlockingOSCUDPServer((host, port), dispatcher)
        except OSError as exc:
            raise MidgetError(f"--clock-osc {listen}: cannot listen on {host}:{port} ({exc.strerror or exc})") from None
        self.address = self._server.server_address            # (host, port): the port when 0 was asked
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="midget-clock-osc", daemon=True)
        self._thread.start()

    def _message(self, address: str, *args) -> None:
        try:
            cmd = command_of(address, args)
            if cmd is not None:
                self.on_command(*cmd)
            self.received += 1
        except MidgetError as exc:
            self.errors += 1
            self.last_error = str(exc)

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._thread.join(timeout=2.0)
            self._server = None
