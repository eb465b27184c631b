"""The web app's HTTP API (FastAPI) and static page.

Endpoints (JSON unless said; errors are ``{"error": message}`` with a 4xx/5xx status):

- ``GET /``: the page; ``/static/...`` its scripts; ``/vendor/three/...`` three.js (npm).
- ``POST /api/jobs``: multipart form: ``task`` (capture | generate), ``photo`` (file, for
  capture or as generate's reference image), ``prompt``, ``size``, ``tileable``, ``seed``,
  ``samples``, ``average`` (draws averaged into each result, 1-8), ``steps``, ``guidance``,
  ``colour`` (capture colour anchoring: off | mean | local | detail | photo, empty for the model's choice),
  ``even_light`` (capture: the photo's broad lighting evened first, off | on | auto, empty for the model's choice),
  ``relief`` (the relief's strength, 0 flat to 1 as drawn, empty for the model's choice),
  ``metal_floor`` (on | off: faint metalness made 0 or kept as drawn, empty for the model's choice),
  ``mask`` (capture: an image of the photo's shape, white = regenerate, the paper's inpainting) and
  ``source`` (a job id: take that job's photo instead of an upload; "Regenerate region"). Returns the job
  with its queue position.
- ``GET /api/jobs``: every job, newest first (the history, finished ones kept on disk).
- ``GET /api/jobs/{id}``, ``POST /api/jobs/{id}/cancel``, ``DELETE /api/jobs/{id}``.
- ``GET /api/jobs/{id}/events``: server-sent events, one JSON job per change, until done.
- ``GET /api/jobs/{id}/files/{result}/{file}``: a map, preview or export of a result.
- ``GET /api/env/{name}.exr``: a procedural environment for the 3D preview.
- ``GET /api/info``: the model in use and the limits.

Security: binds to 127.0.0.1 by default; uploads are size-limited and decoded by the
foundation's photo loader before a job is queued; ids are random and validated; files
are served only from inside the data folder, by name from the job's own result list.
"""


import asyncio
import json
import os
import re
from pathlib import Path

from controlmat.app.jobs import Job, JobStore, valid_id
from controlmat.choices import EVEN_LIGHT_MODES
from controlmat.errors import InputError
from controlmat.material.colour import COLOUR_MODES, check_tileable
from controlmat.material.strength import check_strength

STATIC = Path(__file__).resolve().parent / "static"
REPO_NODE_MODULES = Path(__file__).resolve().parents[3] / "node_modules"
MAX_UPLOAD = 25 * 1024 * 1024
MAX_SAMPLES = 4
MAX_AVERAGE = 8
SIZES = (256, 512, 1024, 2048)
ENVIRONMENTS = ("studio", "sky", "sunset", "overcast")
FILE_RE = re.compile(r"^[A-Za-z0-9_.-]{1,128}$")


def three_dir() -> Path | None:
    """three.js as installed by `npm ci` (the Makefile's set-up): the package's static copy
    first, then the repository's node_modules."""
    env = os.environ.get("CONTROLMAT_THREE_DIR")
    for p in ([Path(env)] if env else []) + [STATIC / "vendor" / "three", REPO_NODE_MODULES / "three"]:
        if (p / "build" / "three.module.js").is_file():
            return p
    return None


def _int(value, name: str, lo: int, hi: int, default: int | None) -> int | None:
    if value in (None, ""):
        return default
    try:
        v = int(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a whole number, got {value!r}") from None
    if not lo <= v <= hi:
        raise InputError(f"{name} must be between {lo} and {hi}, got {v}")
    return v


def _number(value, name: str) -> float | None:
    """A form's number field: None when it is empty (the model's choice)."""
    try:
        return None if value in (None, "") else float(value)
    except ValueError:
        raise InputError(f"{name} must be a number, got {value!r}") from None


def _choice(value, name: str, choices) -> str | None:
    """A form's choice field: None when it is empty (the model's choice)."""
    if not value:
        return None
    if value not in choices:
        allowed = " or ".join(choices) if len(choices) == 2 else "one of " + ", ".join(choices)
        raise InputError(f"{name} must be {allowed}, or empty for the model's choice, got {value!r}")
    return value


def parse_options(form: dict) -> dict:
    size = _int(form.get("size"), "size", 64, 4096, 512)
    if size % 64:
        raise InputError("size must be a multiple of 64")
    guidance = _number(form.get("guidance"), "guidance")
    if guidance is not None and not 0 <= guidance <= 20:
        raise InputError("guidance must be between 0 and 20")
    colour = _choice(form.get("colour"), "colour", COLOUR_MODES)
    even = _choice(form.get("even_light"), "even_light", EVEN_LIGHT_MODES)
    relief = _number(form.get("relief"), "relief")
    check_strength("relief", relief)
    floor = _choice(form.get("metal_floor"), "metal_floor", ("on", "off"))
    tileable = str(form.get("tileable", "false")).lower() in ("1", "true", "on", "yes")
    check_tileable(colour, tileable)
    return {
        "size": size,
        "tileable": tileable,
        "seed": _int(form.get("seed"), "seed", 0, 2**31 - 1, None),
        "samples": _int(form.get("samples"), "samples", 1, MAX_SAMPLES, 1),
        "average": _int(form.get("average"), "average", 1, MAX_AVERAGE, 1),
        "steps": _int(form.get("steps"), "steps", 1, 200, 50),
        "guidance": guidance,
        "colour": colour,
        "even_light": even,
        "relief": relief,
        "metal_floor": None if floor is None else floor == "on",
    }


def _check_upload(data: bytes, filename: str, what: str, types: dict[str, str]) -> str:
    """The checks every upload passes: not empty, not too large, of a supported type
    (``types``: extension -> format name); returns its extension."""
    if not data:
        raise InputError(f"the uploaded {what} is empty")
    if len(data) > MAX_UPLOAD:
        raise InputError(f"the {what} is larger than {MAX_UPLOAD // (1024 * 1024)} MB")
    ext = Path(filename or "").suffix.lower()
    if ext not in types:
        names = ", ".join(dict.fromkeys(types.values()))
        raise InputError(f"{filename or 'the ' + what}: not a supported image type for a {what} ({names})")
    return ext


_MASK_TYPES = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".webp": "WebP", ".bmp": "BMP", ".tif": "TIFF",
               ".tiff": "TIFF"}
_PHOTO_TYPES = {**_MASK_TYPES, ".exr": "EXR"}


def check_mask_upload(data: bytes, filename: str, photo: bytes, photo_name: str) -> str:
    """Validate an uploaded mask against its photo (the CLI's checks); the name to store it under."""
    import tempfile

    from controlmat.material.images import check_mask, oriented_size

    ext = _check_upload(data, filename, "mask", _MASK_TYPES)
    with tempfile.TemporaryDirectory() as d:
        m, ph = Path(d) / f"mask{ext}", Path(d) / photo_name
        m.write_bytes(data)
        ph.write_bytes(photo)
        check_mask(m, oriented_size(ph), name=filename or "the mask")
    return f"mask{ext}"


def check_photo(data: bytes, filename: str) -> str:
    """Validate an upload with the foundation's loader; return the name to store it under."""
    import tempfile

    from controlmat.material.io import load_photo

    ext = _check_upload(data, filename, "photo", _PHOTO_TYPES)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"upload{ext}"
        p.write_bytes(data)
        try:
            load_photo(p)
        except InputError as e:
            raise InputError(str(e).replace(str(p), filename or "the upload")) from None
    return f"photo{ext}"


class Runner:
    """Runs one job with the model (loaded once, on first use)."""

    def __init__(self, model_dir: Path | None, device: str = "cpu"):
        self.model_dir, self.device, self._bundle = model_dir, device, None

    @property
    def bundle(self):
        if self._bundle is None:
            from controlmat.models.bundle import load_bundle
            from controlmat.models.shipped import default_model_dir

            self._bundle = load_bundle(self.model_dir or default_model_dir(), device=self.device).channels_last()
        return self._bundle

    def __call__(self, job: Job, folder: Path, progress) -> list[dict]:
        from controlmat.material.io import load_photo
        from controlmat.material.maps import has_cutouts
        from controlmat.outputs import write_result
        from controlmat.pipeline import (
            SamplingOptions,
            capture,
            generate,
            scales,
            target_size,
            total_units,
        )

        o = job.options
        opts = SamplingOptions(size=(o["size"], o["size"]), steps=o["steps"], guidance=o["guidance"], seed=o["seed"],
                               samples=o["samples"], average=o.get("average", 1), tileable=o["tileable"],
                               colour=o.get("colour"), even_light=o.get("even_light"),
                               relief=o.get("relief"), metal_floor=o.get("metal_floor")).check()
        bundle = self.bundle
        photo = load_photo(folder / job.photo) if job.photo else None
        mask = None
        if job.mask:
            import torch

            from controlmat.material.images import read_mask
            from controlmat.models.bundle import sha256

            mask = torch.from_numpy(read_mask(folder / job.mask))
        is_capture = job.task == "capture"
        if is_capture:
            target = target_size((photo.shape[-1], photo.shape[-2]), opts)
        else:
            target = target_size(opts.size, opts)
        total = max(1, total_units(bundle, scales(bundle, target, opts, photo=is_capture), opts,
                                   photo=is_capture, masked=mask is not None) * opts.samples)
        done = [0]

        def units(n: int) -> None:
            done[0] += n
            progress(0.95 * done[0] / total, f"denoising and decoding ({done[0]}/{total})")

        progress(0.0, "loading" if self._bundle is None else "starting")
        if job.task == "capture":
            results = capture(photo, bundle, opts, mask=mask, progress=units)
        else:
            results = generate(bundle, opts, prompt=job.prompt, image=photo, progress=units)
        out = []
        for k, r in enumerate(results):
            name = f"material_{k}"
            progress(0.95 + 0.05 * k / len(results), f"writing {name}")
            r.meta["photo"] = job.photo
            if job.mask:
                r.meta["mask"] = {**r.meta.get("mask", {}), "file": job.mask, "sha256": sha256(folder / job.mask)}
            write_result(r.maps, folder / name, meta=r.meta, exports=["glb", "mtlx", "zip"], overwrite=True)
            doc = json.loads((folder / name / "material.json").read_text())
            out.append({
                "name": name,
                "maps": {role: v["file"] for role, v in doc["maps"].items()},
                "previews": {p: f"{p}.png" for p in ("render", "clay", "tiled")},
                "downloads": {"zip": f"{name}.zip", "glb": f"{name}.glb", "mtlx": f"{name}.mtlx"},
                "size": r.meta["size"], "seed": r.meta["seed"], "seconds": r.meta["seconds"],
                "has_alpha": has_cutouts(r.maps.opacity) if r.maps.opacity is not None else False,
                "displacement_scale": doc.get("height", {}).get("displacement_scale"),
            })
        return out


def create_app(data_dir: str | os.PathLike, *, model_dir: str | os.PathLike | None = None, device: str = "cpu",
               runner=None):
    from fastapi import FastAPI, File, Form, Request, UploadFile
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import (
        FileResponse,
        HTMLResponse,
        JSONResponse,
        Response,
        StreamingResponse,
    )
    from fastapi.staticfiles import StaticFiles
    from starlette.exceptions import HTTPException as StarletteHTTPException

    store = JobStore(data_dir, runner or Runner(Path(model_dir) if model_dir else None, device))
    app = FastAPI(title="controlmat", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.store = store

    @app.exception_handler(InputError)
    async def _input_error(_req, exc: InputError):
        return JSONResponse({"error": str(exc)}, status_code=400)

    @app.exception_handler(KeyError)
    async def _missing(_req, exc: KeyError):
        return JSONResponse({"error": "no such job"}, status_code=404)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_req, exc: StarletteHTTPException):
        return JSONResponse({"error": str(exc.detail)}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_req, exc: RequestValidationError):
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(x) for x in first.get("loc", []) if x != "body")
        return JSONResponse({"error": f"bad request: {where} {first.get('msg', '')}".strip()}, status_code=400)

    @app.exception_handler(Exception)
    async def _bug(_req, exc: Exception):
        import traceback

        traceback.print_exception(exc)
        return JSONResponse({"error": f"internal error ({type(exc).__name__}); see the server's log"}, status_code=500)

    @app.get("/", response_class=HTMLResponse)
    async def index():
        return HTMLResponse((STATIC / "index.html").read_text(encoding="utf-8"))

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    three = three_dir()
    if three is not None:
        app.mount("/vendor/three", StaticFiles(directory=three), name="three")

    @app.get("/api/info")
    async def info():
        r = store.runner
        return {"model": str(getattr(r, "model_dir", None) or "shipped"), "max_upload": MAX_UPLOAD,
                "sizes": SIZES, "max_samples": MAX_SAMPLES, "max_average": MAX_AVERAGE, "environments": ENVIRONMENTS,
                "three": three is not None}

    @app.post("/api/jobs")
    async def submit(request: Request, task: str = Form("capture"), photo: UploadFile | None = File(None),  # noqa: B008
                     prompt: str | None = Form(None), size: str | None = Form(None), tileable: str | None = Form(None),
                     seed: str | None = Form(None), samples: str | None = Form(None), steps: str | None = Form(None),
                     guidance: str | None = Form(None), colour: str | None = Form(None),
                     even_light: str | None = Form(None), relief: str | None = Form(None),
                     metal_floor: str | None = Form(None),
                     average: str | None = Form(None), mask: UploadFile | None = File(None),  # noqa: B008
                     source: str | None = Form(None)):
        length = request.headers.get("content-length")
        if length and length.isdigit() and int(length) > MAX_UPLOAD + 1024 * 1024:
            return JSONResponse({"error": f"the upload is larger than {MAX_UPLOAD // (1024 * 1024)} MB"}, status_code=413)
        if task not in ("capture", "generate"):
            raise InputError("task must be capture or generate")
        options = parse_options({"size": size, "tileable": tileable, "seed": seed, "samples": samples,
                                 "average": average, "steps": steps, "guidance": guidance, "colour": colour,
                                 "even_light": even_light, "relief": relief, "metal_floor": metal_floor})
        upload = None
        if source:  # "Regenerate region": the photo of a finished job
            src = store.get(valid_id(source))
            if not src.photo:
                raise InputError("that job has no photo to take")
            upload = (src.photo, (store.folder(src.id) / src.photo).read_bytes())
        elif photo is not None and photo.filename:
            data = await photo.read(MAX_UPLOAD + 1)
            name = await asyncio.to_thread(check_photo, data, photo.filename)
            upload = (name, data)
        if task == "capture" and upload is None:
            raise InputError("a capture needs a photo")
        mask_upload = None
        if mask is not None and mask.filename:
            if task != "capture":
                raise InputError("a mask is for a capture: it marks a region of the photo to regenerate")
            data = await mask.read(MAX_UPLOAD + 1)
            mask_upload = (await asyncio.to_thread(check_mask_upload, data, mask.filename, upload[1], upload[0]), data)
        prompt = (prompt or "").strip() or None
        if prompt is not None and len(prompt) > 500:
            raise InputError("the prompt is longer than 500 characters")
        if task == "generate" and prompt and upload:
            raise InputError("give a prompt or a reference image, not both")
        job = store.submit(task, options, photo=upload, prompt=prompt if task == "generate" else None,
                           mask=mask_upload, source=source or None)
        return JSONResponse(job.public(store.position(job.id)), status_code=201)

    @app.get("/api/jobs")
    async def jobs():
        return {"jobs": store.list()}

    @app.get("/api/jobs/{job_id}")
    async def job(job_id: str):
        j = store.get(job_id)
        return j.public(store.position(j.id))

    @app.post("/api/jobs/{job_id}/cancel")
    async def cancel(job_id: str):
        j = store.cancel(job_id)
        return j.public(store.position(j.id))

    @app.delete("/api/jobs/{job_id}")
    async def delete(job_id: str):
        store.delete(job_id)
        return Response(status_code=204)

    @app.get("/api/jobs/{job_id}/events")
    async def events(job_id: str):
        j = store.get(job_id)

        async def stream():
            last = None
            while True:
                doc = json.dumps(j.public(store.position(j.id)))
                if doc != last:
                    last = doc
                    yield f"data: {doc}\n\n"
                if j.state in ("done", "failed", "cancelled"):
                    return
                await asyncio.to_thread(store.wait_change, 1.0)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    @app.get("/api/jobs/{job_id}/files/{result}/{name}")
    async def file(job_id: str, result: str, name: str):
        j = store.get(job_id)
        res = next((r for r in j.results if r["name"] == result), None)
        allowed = set()
        if res is not None:
            allowed = {*res["maps"].values(), *res["previews"].values(), *res["downloads"].values(), "material.json"}
        if res is None or name not in allowed or not FILE_RE.match(name):
            return JSONResponse({"error": "no such file"}, status_code=404)
        folder = store.folder(valid_id(job_id)).resolve()
        path = (folder / result / name).resolve()
        if folder not in path.parents or not path.is_file():
            return JSONResponse({"error": "no such file"}, status_code=404)
        download = name.endswith((".zip", ".glb", ".mtlx"))
        return FileResponse(path, filename=name if download else None,
                            content_disposition_type="attachment" if download else "inline")

    @app.get("/api/jobs/{job_id}/photo")
    async def photo_file(job_id: str):
        j = store.get(job_id)
        if not j.photo:
            return JSONResponse({"error": "this job has no photo"}, status_code=404)
        return FileResponse(store.folder(job_id) / j.photo)

    @app.get("/api/env/{name}.exr")
    async def environment(name: str):
        if name not in ENVIRONMENTS:
            return JSONResponse({"error": f"unknown environment; choose one of {', '.join(ENVIRONMENTS)}"}, status_code=404)
        data = await asyncio.to_thread(environment_exr, name)
        return Response(data, media_type="image/x-exr", headers={"Cache-Control": "max-age=86400"})

    return app


_ENV_CACHE: dict[str, bytes] = {}


def environment_exr(name: str) -> bytes:
    """A procedural environment map as EXR bytes (the renderer's own skies and studio)."""
    if name in _ENV_CACHE:
        return _ENV_CACHE[name]
    import tempfile

    from controlmat.material.images import write_image
    from controlmat.render.lights import procedural_sky, studio

    env = {"studio": lambda: studio(256),
           "sky": lambda: procedural_sky(256, sun_elevation=45, sun_azimuth=40),
           "sunset": lambda: procedural_sky(256, sun_elevation=8, sun_azimuth=100),
           "overcast": lambda: procedural_sky(256, sun_elevation=60, sun_azimuth=0, overcast=0.9)}[name]()
    rad = (env.radiance * env.intensity).clamp_min(0).float()
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "env.exr"
        write_image(p, rad.numpy().transpose(1, 2, 0))
        data = p.read_bytes()
    _ENV_CACHE[name] = data
    return data


def serve(host: str = "127.0.0.1", port: int = 8000, *, data_dir: str | os.PathLike, model_dir=None,
          device: str = "cpu", log=print) -> None:
    import uvicorn

    if host not in ("127.0.0.1", "localhost", "::1"):
        log(f"warning: serving on {host}: anyone who can reach this machine can use the app and read its results")
    app = create_app(data_dir, model_dir=model_dir, device=device)
    log(f"controlmat: http://{host}:{port}/  (results in {Path(data_dir).resolve()}; Ctrl-C stops)")
    uvicorn.run(app, host=host, port=port, log_level="warning")


__all__ = ["create_app", "serve"]
