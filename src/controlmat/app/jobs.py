"""Jobs of the web app: one worker thread runs captures and generations in turn.

Each job lives in ``DATA/jobs/<id>/`` (``id``: 16 random hex digits): ``job.json`` (state,
options, progress, results, error), the uploaded photo, and one material folder per
result in the CLI's output layout (maps, material.json, previews, exports). A restarted
server lists the finished jobs again; jobs that were queued or running when it stopped are
marked failed, with a message saying so.
"""

from __future__ import annotations

import json
import os
import queue
import re
import secrets
import shutil
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from controlmat.errors import InputError

ID_RE = re.compile(r"^[0-9a-f]{16}$")


class Cancelled(Exception):
    pass


@dataclass
class Job:
    id: str
    task: str  # capture | generate
    options: dict
    created: float
    state: str = "queued"
    progress: float = 0.0  # 0 .. 1
    message: str = ""
    error: str | None = None
    photo: str | None = None  # file name inside the job folder
    mask: str | None = None  # capture: an inpainting mask's file name inside the job folder (white = regenerate)
    source: str | None = None  # the job whose photo this one took ("Regenerate region")
    prompt: str | None = None
    results: list[dict] = field(default_factory=list)
    seconds: float | None = None

    def public(self, position: int | None = None) -> dict:
        d = asdict(self)
        d["position"] = position
        return d


def valid_id(job_id: str) -> str:
    if not isinstance(job_id, str) or not ID_RE.match(job_id):
        raise InputError("unknown job id")
    return job_id


class JobStore:
    """Jobs on disk plus the queue of the worker."""

    def __init__(self, root: str | os.PathLike, runner: Callable[[Job, Path, Callable[[float, str], None]], list[dict]]):
        self.root = Path(root).resolve()
        (self.root / "jobs").mkdir(parents=True, exist_ok=True)
        self.runner = runner
        self.jobs: dict[str, Job] = {}
        self.order: list[str] = []  # queued ids, in order
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)
        self.queue: queue.Queue[str | None] = queue.Queue()
        self.cancel_flags: dict[str, threading.Event] = {}
        self._load()
        self.worker = threading.Thread(target=self._work, name="controlmat-worker", daemon=True)
        self.worker.start()

    # ----------------------------------------------------------------- disk
    def folder(self, job_id: str) -> Path:
        return self.root / "jobs" / valid_id(job_id)

    def _save(self, job: Job) -> None:
        path = self.folder(job.id) / "job.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(job), indent=2))
        os.replace(tmp, path)

    def _load(self) -> None:
        for p in sorted((self.root / "jobs").iterdir()):
            if not (p.is_dir() and ID_RE.match(p.name) and (p / "job.json").is_file()):
                continue
            try:
                job = Job(**json.loads((p / "job.json").read_text()))
            except (TypeError, ValueError):
                continue
            if job.state in ("queued", "running"):
                job.state, job.error = "failed", "the server stopped before this job finished; submit it again"
                self._save(job)
            self.jobs[job.id] = job

    # ----------------------------------------------------------------- API
    def submit(self, task: str, options: dict, *, photo: tuple[str, bytes] | None = None,
               prompt: str | None = None, mask: tuple[str, bytes] | None = None, source: str | None = None) -> Job:
        job_id = secrets.token_hex(8)
        folder = self.folder(job_id)
        folder.mkdir()
        job = Job(id=job_id, task=task, options=options, created=time.time(), prompt=prompt, source=source)
        for upload, attr in ((photo, "photo"), (mask, "mask")):
            if upload is not None:
                name, data = upload
                setattr(job, attr, name)
                (folder / name).write_bytes(data)
        with self.lock:
            self.jobs[job_id] = job
            self.order.append(job_id)
            self.cancel_flags[job_id] = threading.Event()
            self._save(job)
            self.changed.notify_all()
        self.queue.put(job_id)
        return job

    def position(self, job_id: str) -> int | None:
        """0 = running or next; None when not waiting."""
        try:
            return self.order.index(job_id)
        except ValueError:
            return None

    def get(self, job_id: str) -> Job:
        job = self.jobs.get(valid_id(job_id))
        if job is None:
            raise KeyError(job_id)
        return job

    def list(self) -> list[dict]:
        with self.lock:
            return [j.public(self.position(j.id)) for j in sorted(self.jobs.values(), key=lambda j: -j.created)]

    def cancel(self, job_id: str) -> Job:
        job = self.get(job_id)
        with self.lock:
            if job.state == "queued":
                job.state, job.message = "cancelled", "cancelled before it started"
                if job_id in self.order:
                    self.order.remove(job_id)
                self._save(job)
                self.changed.notify_all()
            elif job.state == "running":
                self.cancel_flags[job_id].set()
        return job

    def delete(self, job_id: str) -> None:
        job = self.get(job_id)
        if job.state in ("queued", "running"):
            raise InputError("cancel the job before deleting it")
        with self.lock:
            self.jobs.pop(job_id, None)
            shutil.rmtree(self.folder(job_id), ignore_errors=True)
            self.changed.notify_all()

    def wait_change(self, timeout: float) -> None:
        with self.lock:
            self.changed.wait(timeout)

    def stop(self) -> None:
        self.queue.put(None)

    # ----------------------------------------------------------------- worker
    def _update(self, job: Job, **kw: Any) -> None:
        with self.lock:
            for k, v in kw.items():
                setattr(job, k, v)
            self._save(job)
            self.changed.notify_all()

    def _work(self) -> None:
        while True:
            job_id = self.queue.get()
            if job_id is None:
                return
            job = self.jobs.get(job_id)
            if job is not None and job.state == "queued":
                self._run(job)

    def _run(self, job: Job) -> None:
        flag = self.cancel_flags[job.id]
        self._update(job, state="running", message="starting")
        t0 = time.perf_counter()
        last = [0.0]

        def progress(fraction: float, message: str) -> None:
            if flag.is_set():
                raise Cancelled()
            now = time.perf_counter()
            if now - last[0] > 0.2 or fraction >= 1:
                last[0] = now
                self._update(job, progress=round(min(1.0, fraction), 4), message=message)

        try:
            results = self.runner(job, self.folder(job.id), progress)
            self._update(job, state="done", progress=1.0, message="done", results=results,
                         seconds=round(time.perf_counter() - t0, 2))
        except Cancelled:
            self._update(job, state="cancelled", message="cancelled")
        except InputError as e:
            self._update(job, state="failed", error=str(e), message="failed")
        except Exception as e:  # noqa: BLE001 - a bug: keep the server alive, say so, log the traceback
            traceback.print_exc()
            self._update(job, state="failed", message="failed",
                         error=f"internal error ({type(e).__name__}); see the server's log")
        finally:
            with self.lock:
                if job.id in self.order:
                    self.order.remove(job.id)
                self.changed.notify_all()
