"""Scripted key presses for the hardware recorder tests."""

import time


class ScriptedKeys:
    """Key presses, each ``gap`` seconds after the previous one was delivered (the first after the first poll).

    Gaps rather than absolute times: a loop starved by a loaded machine delivers a key late, and with absolute
    times the next episode would then be shorter than scripted.
    """

    def __init__(self, script: list[tuple[float, str]]) -> None:
        self.script = list(script)
        self.last: float | None = None

    def poll(self) -> str | None:
        now = time.monotonic()
        self.last = self.last or now
        if self.script and now - self.last >= self.script[0][0]:
            self.last = now
            return self.script.pop(0)[1]
        return None


class DeadManUntilTakeover:
    """The terminal of a rollout with corrections (``cli.keys.TerminalKeys``' place): SPACE held (once per poll, as
    a held key repeats), then ``q`` ``after_s`` after an intervention episode appears in ``corrections`` (or at
    ``deadline_s``)."""

    def __init__(self, corrections, after_s: float = 3.0, deadline_s: float = 45.0) -> None:  # noqa: ANN001
        self.corrections, self.after_s, self.deadline_s = corrections, after_s, deadline_s
        self.held = False

    def __call__(self) -> "DeadManUntilTakeover":  # monkeypatched in for the TerminalKeys class
        return self

    def __enter__(self):  # noqa: ANN204
        self.t0, self.seen = time.monotonic(), None
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def poll(self) -> str | None:
        now = time.monotonic()
        if self.seen is None and list(self.corrections.glob("episode_*.mcap")):
            self.seen = now
        if now - self.t0 > self.deadline_s or (self.seen is not None and now - self.seen > self.after_s):
            return "q"
        self.held = not self.held
        return " " if self.held else None
