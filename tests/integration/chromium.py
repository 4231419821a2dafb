"""Headless Chromium driven over its DevTools pipe (no websocket library): open a page, wait, screenshot."""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

# WebGL without a GPU: ANGLE on SwiftShader, Chromium's CPU renderer (it refuses without the unsafe flag).
FLAGS = ("--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--ignore-gpu-blocklist", "--no-first-run", "--no-default-browser-check", "--disable-extensions",
         "--mute-audio", "--remote-debugging-pipe",
         # a tab we drive is never a background tab: no throttled timers, frames or renderer
         "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
         "--disable-backgrounding-occluded-windows")  # fmt: skip


def executable() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


class Chromium:
    """A headless Chromium whose DevTools protocol runs over fds 3 (commands in) and 4 (replies out)."""

    def __init__(self, width: int = 1600, height: int = 1000) -> None:
        self.size = (width, height)
        exe = executable()
        if exe is None:
            raise FileNotFoundError("chromium is not installed")
        self._profile = tempfile.TemporaryDirectory(prefix="upaa-chromium-")
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        args = [exe, *FLAGS, f"--window-size={width},{height}", f"--user-data-dir={self._profile.name}",
                "about:blank"]  # fmt: skip

        def fds() -> None:  # in the child: its fd 3 reads our commands, its fd 4 writes the replies
            r, w = os.dup(to_child_r), os.dup(from_child_w)  # above 4: the two dup2 below cannot collide
            os.dup2(r, 3)
            os.dup2(w, 4)
            os.setsid()

        self.log = open(Path(self._profile.name) / "chromium.log", "w")  # noqa: SIM115 - closed in close()
        out = {"stdin": subprocess.DEVNULL, "stdout": self.log, "stderr": subprocess.STDOUT}
        self.proc = subprocess.Popen(args, **out, pass_fds=(3, 4, to_child_r, from_child_w), preexec_fn=fds)
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []  # what the browser told us unasked (console, logs)

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None,
             timeout_s: float = 60.0) -> dict[str, Any]:  # fmt: skip
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if "method" in reply:
                    self.events.append(reply)
                elif reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply["result"]
                # a reply to an earlier call that timed out is dropped
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._from_child], [], [], left)[0]:
                break
            chunk = os.read(self._from_child, 1 << 20)
            if not chunk:
                raise RuntimeError(f"chromium exited during {method}")
            self._buf += chunk
        raise TimeoutError(method)

    def open(self, url: str) -> str:
        """A new tab at url, its network requests reported (self.requests); returns its session id."""
        target = self.call("Target.createTarget", {"url": url})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.call("Network.enable", {}, session)  # from here on: the page's own bundle may come before
        metrics = {"width": self.size[0], "height": self.size[1], "deviceScaleFactor": 1, "mobile": False}
        self.call("Emulation.setDeviceMetricsOverride", metrics, session)  # the page's size, exactly
        return session

    def capture(self, session: str, out: Path) -> Path:
        """A PNG of the tab as it is now."""
        self.call("Page.bringToFront", {}, session)
        params = {"format": "png", "optimizeForSpeed": True}
        data = self.call("Page.captureScreenshot", params, session, timeout_s=300.0)["data"]
        out.write_bytes(base64.b64decode(data))
        return out

    def wait_for(self, session: str, expression: str, timeout_s: float) -> bool:
        """Until the JavaScript expression is true in the tab (polled each second); False at timeout_s.
        An evaluation waits for the page's main thread, which compiling the page's code can hold for
        a minute on busy cores: each one may take what is left of timeout_s."""
        deadline = time.monotonic() + timeout_s
        params = {"expression": expression, "returnByValue": True}
        while (left := deadline - time.monotonic()) > 0:
            try:
                reply = self.call("Runtime.evaluate", params, session, timeout_s=left)
            except TimeoutError:
                return False
            if reply.get("result", {}).get("value") is True:
                return True
            time.sleep(1.0)
        return False

    def requests(self) -> list[str]:
        """The URLs the tabs have requested so far."""
        return [
            e["params"]["request"]["url"] for e in self.events if e["method"] == "Network.requestWillBeSent"
        ]

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, 9)
            self.proc.wait(10)
        for fd in (self._to_child, self._from_child):
            os.close(fd)
        self.log.close()
        self._profile.cleanup()
