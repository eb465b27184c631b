"""The web app's API with FastAPI's TestClient and the tiny model: jobs run, progress and
results come back, files are served only from the job's results, bad uploads and ids are
clear JSON errors, and a restarted server lists its finished jobs."""

from __future__ import annotations

import io
import json
import time
import zipfile

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from controlmat.app.server import create_app  # noqa: E402


def png(size=(64, 64), seed=0) -> bytes:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    Image.fromarray((rng.random((*size, 3)) * 255).astype(np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from controlmat.models.bundle import build_bundle, save_bundle

    d = tmp_path_factory.mktemp("model") / "tiny"
    save_bundle(build_bundle("tiny", seed=0), d)
    return d


def wait(client, job_id, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        j = client.get(f"/api/jobs/{job_id}").json()
        if j["state"] in ("done", "failed", "cancelled"):
            return j
        time.sleep(0.1)
    raise AssertionError(f"job {job_id} did not finish: {j}")


FORM = {"task": "capture", "size": "64", "steps": "2", "seed": "3", "tileable": "true", "colour": "local",
        "even_light": "on", "relief": "0.5", "metal_floor": "off"}


def test_capture_job_end_to_end(tiny_model, tmp_path):
    client = TestClient(create_app(tmp_path / "data", model_dir=tiny_model))
    assert client.get("/").status_code == 200
    assert "controlmat" in client.get("/").text
    r = client.post("/api/jobs", data=FORM, files={"photo": ("wall.png", png(), "image/png")})
    assert r.status_code == 201, r.text
    job = wait(client, r.json()["id"])
    assert job["state"] == "done", job
    assert job["options"]["colour"] == "local" and job["options"]["even_light"] == "on"
    assert job["options"]["relief"] == 0.5
    doc = json.loads((tmp_path / "data" / "jobs" / job["id"] / "material_0" / "material.json").read_text())
    assert doc["generation"]["light"]["evened"] is True
    assert doc["options"]["relief"] == 0.5 and doc["options"]["metal_floor"] is False
    res = job["results"][0]
    assert set(res["maps"]) >= {"basecolor", "normal", "height", "roughness", "metallic"}
    assert res["displacement_scale"] > 0  # the viewer's displacement starts there
    base = f"/api/jobs/{job['id']}/files/{res['name']}"
    img = client.get(f"{base}/{res['maps']['basecolor']}")
    assert img.status_code == 200 and Image.open(io.BytesIO(img.content)).size == (64, 64)
    z = client.get(f"{base}/{res['downloads']['zip']}")
    assert z.status_code == 200 and "attachment" in z.headers["content-disposition"]
    names = zipfile.ZipFile(io.BytesIO(z.content)).namelist()
    assert any("basecolor" in n for n in names) and any("normal" in n for n in names)
    assert client.get(f"{base}/{res['downloads']['glb']}").content[:4] == b"glTF"
    assert client.get(f"/api/jobs/{job['id']}/photo").status_code == 200
    # events: a finished job's stream gives its final state and ends
    ev = client.get(f"/api/jobs/{job['id']}/events")
    lines = [json.loads(x[6:]) for x in ev.text.splitlines() if x.startswith("data: ")]
    assert lines[-1]["state"] == "done"
    assert client.get("/api/env/studio.exr").content[:4] == b"\x76\x2f\x31\x01"  # EXR magic


def test_generate_and_variations(tiny_model, tmp_path):
    client = TestClient(create_app(tmp_path / "data", model_dir=tiny_model))
    r = client.post("/api/jobs", data={"task": "generate", "size": "64", "steps": "2", "samples": "2", "average": "2"})
    assert r.status_code == 201, r.text
    job = wait(client, r.json()["id"])
    assert job["state"] == "done" and len(job["results"]) == 2 and job["options"]["average"] == 2


def test_bad_requests_are_json_errors(tiny_model, tmp_path):
    client = TestClient(create_app(tmp_path / "data", model_dir=tiny_model))
    cases = [
        ({"task": "capture"}, {"photo": ("x.png", b"not an image", "image/png")}, "x.png"),
        ({"task": "capture"}, {"photo": ("x.png", b"", "image/png")}, "empty"),
        ({"task": "capture"}, {"photo": ("x.exe", png(), "application/octet-stream")}, "not a supported"),
        ({"task": "capture"}, None, "needs a photo"),
        ({"task": "capture", "size": "100"}, {"photo": ("a.png", png(), "image/png")}, "multiple of 64"),
        ({"task": "capture", "samples": "99"}, {"photo": ("a.png", png(), "image/png")}, "samples"),
        ({"task": "capture", "average": "9"}, {"photo": ("a.png", png(), "image/png")}, "average"),
        ({"task": "capture", "steps": "x"}, {"photo": ("a.png", png(), "image/png")}, "whole number"),
        ({"task": "capture", "colour": "sepia"}, {"photo": ("a.png", png(), "image/png")}, "colour must be one of"),
        ({"task": "capture", "relief": "2"}, {"photo": ("a.png", png(), "image/png")}, "relief must be between"),
        ({"task": "capture", "relief": "deep"}, {"photo": ("a.png", png(), "image/png")}, "relief must be a number"),
        ({"task": "capture", "metal_floor": "maybe"}, {"photo": ("a.png", png(), "image/png")}, "metal_floor must be on or off"),
        ({"task": "capture", "even_light": "always"}, {"photo": ("a.png", png(), "image/png")}, "even_light must be one of"),
        ({"task": "capture", "colour": "detail", "tileable": "true"}, {"photo": ("a.png", png(), "image/png")},
         "do not tile"),
        ({"task": "explode"}, None, "task"),
    ]
    for data, files, words in cases:
        r = client.post("/api/jobs", data=data, files=files)
        assert r.status_code == 400, (data, r.text)
        assert words in r.json()["error"], (words, r.json())
        assert "Traceback" not in r.text
    assert not any((tmp_path / "data" / "jobs").iterdir())  # nothing half-made
    for bad in ("../../etc", "0123", "zzzzzzzzzzzzzzzz", "%2e%2e%2fetc"):
        r = client.get(f"/api/jobs/{bad}")
        assert r.status_code in (400, 404) and "error" in r.json()
    r = client.get("/api/jobs/0123456789abcdef")
    assert r.status_code == 404 and r.json() == {"error": "no such job"}
    assert client.get("/api/env/../../x.exr").status_code == 404


def test_files_only_from_the_results(tiny_model, tmp_path):
    client = TestClient(create_app(tmp_path / "data", model_dir=tiny_model))
    (tmp_path / "data").mkdir(exist_ok=True)
    (tmp_path / "secret.txt").write_text("no")
    r = client.post("/api/jobs", data=FORM, files={"photo": ("a.png", png(), "image/png")})
    job = wait(client, r.json()["id"])
    base = f"/api/jobs/{job['id']}/files/{job['results'][0]['name']}"
    for name in ("job.json", "..%2F..%2F..%2Fsecret.txt", "../job.json", "material_1"):
        assert client.get(f"{base}/{name}").status_code == 404
    assert client.get(f"/api/jobs/{job['id']}/files/..%2F/basecolor.png").status_code == 404


def test_restart_keeps_finished_jobs_and_fails_interrupted_ones(tiny_model, tmp_path):
    data = tmp_path / "data"
    client = TestClient(create_app(data, model_dir=tiny_model))
    job = wait(client, client.post("/api/jobs", data=FORM, files={"photo": ("a.png", png(), "image/png")}).json()["id"])
    # a job that was running when the server died
    fake = data / "jobs" / "00000000000000ff"
    fake.mkdir()
    (fake / "job.json").write_text(json.dumps({"id": "00000000000000ff", "task": "capture", "options": {},
                                               "created": 1.0, "state": "running"}))
    client2 = TestClient(create_app(data, model_dir=tiny_model))
    jobs = {j["id"]: j for j in client2.get("/api/jobs").json()["jobs"]}
    assert jobs[job["id"]]["state"] == "done"
    assert jobs["00000000000000ff"]["state"] == "failed" and "stopped" in jobs["00000000000000ff"]["error"]
    res = jobs[job["id"]]["results"][0]
    assert client2.get(f"/api/jobs/{job['id']}/files/{res['name']}/{res['maps']['normal']}").status_code == 200


def test_queue_positions_and_cancel(tmp_path):
    import threading

    gate = threading.Event()

    def slow_runner(job, folder, progress):
        progress(0.1, "working")
        for _ in range(200):
            if gate.wait(0.02):
                break
            progress(0.5, "working")
        return []

    client = TestClient(create_app(tmp_path / "data", runner=slow_runner))
    ids = [client.post("/api/jobs", data=FORM, files={"photo": ("a.png", png(), "image/png")}).json()["id"]
           for _ in range(3)]
    time.sleep(0.3)
    assert client.get(f"/api/jobs/{ids[2]}").json()["position"] == 2
    assert client.post(f"/api/jobs/{ids[2]}/cancel").json()["state"] == "cancelled"
    client.post(f"/api/jobs/{ids[0]}/cancel")
    assert wait(client, ids[0])["state"] == "cancelled"
    gate.set()
    assert wait(client, ids[1])["state"] == "done"
    assert client.delete(f"/api/jobs/{ids[1]}").status_code == 204
    assert client.get(f"/api/jobs/{ids[1]}").status_code == 404


def mask_png(size=(64, 64), box=(16, 16, 40, 40), value=255) -> bytes:
    a = np.zeros(size, np.uint8)
    a[box[1] : box[3], box[0] : box[2]] = value
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG")
    return buf.getvalue()


def test_masks_and_regenerating_a_region(tiny_model, tmp_path):
    client = TestClient(create_app(tmp_path / "data", model_dir=tiny_model))
    photo = ("wall.png", png(), "image/png")
    bad = [(mask_png(box=(0, 0, 0, 0)), "empty"), (mask_png(box=(0, 0, 64, 64)), "white everywhere"),
           (mask_png(size=(32, 64)), "aspect ratio")]
    for data, message in bad:
        r = client.post("/api/jobs", data=FORM, files={"photo": photo, "mask": ("m.png", data, "image/png")})
        assert r.status_code == 400 and message in r.json()["error"], r.text
    r = client.post("/api/jobs", data={**FORM, "task": "generate"}, files={"mask": ("m.png", mask_png(), "image/png")})
    assert r.status_code == 400 and "for a capture" in r.json()["error"]
    first = wait(client, client.post("/api/jobs", data=FORM, files={"photo": photo}).json()["id"])
    r = client.post("/api/jobs", data={**FORM, "source": first["id"]},
                    files={"mask": ("m.png", mask_png(size=(32, 32), box=(8, 8, 20, 20)), "image/png")})
    assert r.status_code == 201, r.text
    again = wait(client, r.json()["id"])
    assert again["state"] == "done" and again["source"] == first["id"] and again["mask"] == "mask.png", again
    doc = json.loads((tmp_path / "data" / "jobs" / again["id"] / "material_0" / "material.json").read_text())
    assert doc["generation"]["mask"]["file"] == "mask.png" and doc["generation"]["mask"]["share"] > 0.05
    r = client.post("/api/jobs", data={**FORM, "source": "0123456789abcdef"})
    assert r.status_code == 404, r.text
