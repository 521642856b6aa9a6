"""A client of ``motojax serve`` (standard library and NumPy only, no Ray, no JAX calls).

    client = DockingClient("http://127.0.0.1:8000")
    client.wait_ready(timeout=600)
    sid = client.upload(points)                       # (N, 3) cloud -> scene id
    answer = client.dock(sid, target=[0.9, 0.3, 0.8])  # the service's JSON answer

An answer the service refuses (422 bad input, 404 unknown or evicted scene, 503 full queue or
a lost replica, 500) raises :class:`DockingServiceError` with the status and the server's
message; a 503 carries ``retry_after`` (seconds).
"""

import io
import json
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


class DockingServiceError(RuntimeError):
    """The service answered ``status`` (an HTTP code) with ``message``; ``retry_after`` is the
    ``Retry-After`` seconds of a 503 (None otherwise), ``body`` the answer's JSON object (None
    when it was not one)."""

    def __init__(
        self,
        status: int,
        message: str,
        retry_after: float | None = None,
        body: dict[str, Any] | None = None,
    ):
        super().__init__(f"HTTP {status}: {message}")
        self.status, self.message = status, message
        self.retry_after, self.body = retry_after, body


class DockingClient:
    """HTTP client of one docking service at ``url``; ``timeout`` (s) bounds each request."""

    def __init__(self, url: str = "http://127.0.0.1:8000", timeout: float = 600.0):
        self.url, self.timeout = url.rstrip("/"), float(timeout)

    def upload(self, points: Any, voxel_size: float = 0.02, binary: bool = True) -> str:
        """Store a cloud ``points: (N, 3)`` (m, world frame) on the service; its scene id (a
        content hash: the same cloud gives the same id). ``binary``: send it as ``.npy``
        (compact), else as JSON."""
        points = np.asarray(points, dtype=np.float32)
        if binary:
            buf = io.BytesIO()
            np.save(buf, points, allow_pickle=False)
            query = urllib.parse.urlencode({"voxel_size": voxel_size})
            out = self._request("POST", f"/scenes?{query}", buf.getvalue(), "application/x-npy")
        else:
            body = {"points": points.tolist(), "voxel_size": voxel_size}
            out = self._request("POST", "/scenes", json.dumps(body).encode(), "application/json")
        return out["scene_id"]

    def dock(
        self,
        scene_id: str,
        target: Sequence[float],
        start: Sequence[float] | None = None,
        arm: str | None = None,
        seed: int | None = None,
    ) -> dict[str, Any]:
        """Dock in scene ``scene_id`` for ``target: (3,)``; ``start: (dof,)`` or None (home),
        ``arm`` a name or None (every arm), ``seed`` or None (the service picks one and
        returns it; requests with distinct seeds may share a batch). The service's JSON answer
        (``feasible``, ``base``, ``base_pose``, ``arm``, ``timing``, ...)."""
        body: dict[str, Any] = {"scene_id": scene_id, "target": [float(v) for v in target]}
        if start is not None:
            body["start"] = [float(v) for v in start]
        if arm is not None:
            body["arm"] = arm
        if seed is not None:
            body["seed"] = int(seed)
        return self._request("POST", "/dock", json.dumps(body).encode(), "application/json")

    def metrics(self) -> dict[str, Any]:
        """``GET /metrics``: requests by status, batches, mean batch size, latencies."""
        return self._request("GET", "/metrics")

    def health(self) -> dict[str, Any]:
        """``GET /healthz``'s state (``status`` "ready", "compiling" or "failed", the compiled
        batch sizes), whether ready or not."""
        try:
            return self._request("GET", "/healthz")
        except DockingServiceError as err:
            if err.status != 503:
                raise
            return err.body or {"status": "unavailable", "error": err.message}

    def healthz(self) -> bool:
        """Whether the service answers and is ready (every program compiled)."""
        try:
            return self.health().get("status") == "ready"
        except (OSError, DockingServiceError):
            return False

    def wait_ready(
        self, timeout: float = 3600.0, say: Callable[[str], None] | None = None
    ) -> dict[str, Any]:
        """Poll ``/healthz`` until ready, for at most ``timeout`` s; its state. ``say(line)``
        hears the compile progress. Raises RuntimeError when the solver failed to start,
        TimeoutError when not ready in time."""
        deadline, last = time.monotonic() + timeout, None
        while time.monotonic() < deadline:
            try:
                state = self.health()
            except (OSError, DockingServiceError):  # not listening yet, or still starting
                state = {}
            if state.get("status") == "ready":
                if say:
                    say(f"ready (compiled batch sizes {state['compiled']})")
                return state
            if state.get("status") == "failed":
                raise RuntimeError(f"the solver failed to start: {state.get('error')}")
            line = f"compiling batch sizes {state.get('compiled')} of {state.get('buckets')}"
            if say and state and line != last:
                say(line)
                last = line
            time.sleep(1.0)
        raise TimeoutError(f"{self.url}/healthz not ready after {timeout:.0f} s")

    def _request(
        self, method: str, path: str, body: bytes | None = None, content_type: str | None = None
    ) -> Any:
        headers = {"Content-Type": content_type} if content_type else {}
        req = urllib.request.Request(self.url + path, body, headers, method=method)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as r:
                return json.loads(r.read())
        except urllib.error.HTTPError as err:
            raise _service_error(err) from None
        except urllib.error.URLError as err:
            raise ConnectionError(f"{self.url}: {err.reason}") from None


def _service_error(err: urllib.error.HTTPError) -> DockingServiceError:
    """The service's ``{"error": message}`` (or its text) and ``Retry-After`` of ``err``."""
    text = err.read().decode(errors="replace")
    try:
        state = json.loads(text)
    except ValueError:
        state = None
    message = state.get("error") if isinstance(state, dict) else None
    retry = err.headers.get("Retry-After")
    try:
        retry_after = float(retry) if retry is not None else None
    except ValueError:
        retry_after = None
    body = state if isinstance(state, dict) else None
    return DockingServiceError(err.code, message or text.strip() or err.reason, retry_after, body)
