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
