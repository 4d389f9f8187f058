"""Load a page in headless Chromium and watch it through the DevTools protocol (test helper).

Chromium runs with ``--remote-debugging-pipe``: it reads protocol messages (JSON, each
ended by a NUL byte) from fd 3 and writes to fd 4, so no port is opened. We attach to one
tab with the Runtime, Log, Network and Page domains on, navigate, wait for the load event
and for the page's script to set ``data-ready``, run expressions, and collect every console
message, uncaught exception, log entry (CSP violations land there) and requested URL.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


def chromium_binary() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


@dataclass
class PageLog:
    requests: list[str] = field(default_factory=list)
    console: list[dict] = field(default_factory=list)  # {"type", "text"}
    exceptions: list[str] = field(default_factory=list)
    log: list[dict] = field(default_factory=list)  # {"level", "text", "url"}

    def errors(self) -> list[str]:
        out = [f"console.{c['type']}: {c['text']}" for c in self.console if c["type"] in ("error", "assert", "warning")]
        out += [f"exception: {e}" for e in self.exceptions]
        out += [
            f"log {e['level']}: {e['text']} ({e.get('url')})" for e in self.log if e["level"] in ("error", "warning")
        ]
        return out

    def remote_requests(self) -> list[str]:
        return [u for u in self.requests if not u.startswith(("file:", "data:", "about:"))]


class Browser:
    def __init__(self, binary: str, timeout: float = 40.0):
        self.timeout = timeout
        self._profile = tempfile.mkdtemp(prefix="plvo-chromium-")
        r_cmd, self._w_cmd = os.pipe()  # we write commands, Chromium reads fd 3
        self._r_evt, w_evt = os.pipe()  # Chromium writes fd 4, we read
        args = [
            binary,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--remote-debugging-pipe",
            f"--user-data-dir={self._profile}",
            "about:blank",
        ]
        self.proc = subprocess.Popen(
            ["bash", "-c", f'exec "$0" "$@" 3<&{r_cmd} 4>&{w_evt}', *args],
            pass_fds=(r_cmd, w_evt),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(r_cmd)
        os.close(w_evt)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            self.call(f"{domain}.enable", session=True)

    # -- protocol
    def _send(self, msg: dict) -> None:
        os.write(self._w_cmd, json.dumps(msg).encode() + b"\0")

    def _read(self, deadline: float) -> dict:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._r_evt], [], [], left)[0]:
                raise TimeoutError("chromium: no DevTools message before the deadline")
            chunk = os.read(self._r_evt, 1 << 16)
            if not chunk:
                raise RuntimeError("chromium: DevTools pipe closed (browser exited)")
            self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, params: dict | None = None, session: bool = False) -> dict:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = self.session
        self._send(msg)
        deadline = time.monotonic() + self.timeout
        while True:
            m = self._read(deadline)
            if m.get("id") == self._id:
                if "error" in m:
                    raise RuntimeError(f"chromium: {method}: {m['error']}")
                return m.get("result", {})
            self.events.append(m)

    def wait_event(self, method: str, deadline: float) -> dict:
        for i, m in enumerate(self.events):
            if m.get("method") == method:
                return self.events.pop(i)
        while True:
            m = self._read(deadline)
            if m.get("method") == method:
                return m
            self.events.append(m)

    def evaluate(self, expression: str) -> Any:
        r = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True}, session=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"chromium: evaluate {expression!r}: {r['exceptionDetails']}")
        return r["result"].get("value")

    # -- pages
    def open(self, url: str) -> PageLog:
        """Navigate and wait for the load event and the page script's data-ready."""
        self.events.clear()
        deadline = time.monotonic() + self.timeout
        self.call("Page.navigate", {"url": url}, session=True)
        self.wait_event("Page.loadEventFired", deadline)
        while self.evaluate("document.documentElement.getAttribute('data-ready')") != "1":
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
        return self.page_log()

    def page_log(self) -> PageLog:
        out = PageLog()
        for m in self.events:
            p, meth = m.get("params", {}), m.get("method")
            if meth == "Network.requestWillBeSent":
                out.requests.append(p["request"]["url"])
            elif meth == "Runtime.consoleAPICalled":
                out.console.append(
                    {
                        "type": p["type"],
                        "text": " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"]),
                    }
                )
            elif meth == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.exceptions.append(str((d.get("exception") or {}).get("description") or d.get("text")))
            elif meth == "Log.entryAdded":
                e = p["entry"]
                out.log.append({"level": e["level"], "text": e["text"], "url": e.get("url")})
        return out

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._w_cmd, self._r_evt):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def dump_dom(binary: str, url: str, timeout: float = 60.0) -> str:
    """The DOM after load, the way a user would script it: ``chromium --headless --dump-dom``."""
    with tempfile.TemporaryDirectory(prefix="plvo-chromium-") as prof:
        r = subprocess.run(
            [
                binary,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                f"--user-data-dir={prof}",
                "--dump-dom",
                url,
            ],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=True,
        )
    return r.stdout


def screenshot(binary: str, url: str, png: Path, size: tuple[int, int] = (1400, 1800), timeout: float = 60.0) -> Path:
    with tempfile.TemporaryDirectory(prefix="plvo-chromium-") as prof:
        subprocess.run(
            [
                binary,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--hide-scrollbars",
                f"--user-data-dir={prof}",
                f"--window-size={size[0]},{size[1]}",
                f"--screenshot={png}",
                url,
            ],
            capture_output=True,
            timeout=timeout,
            check=True,
        )
    return png
