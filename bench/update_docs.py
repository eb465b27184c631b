"""`make bench`: run the benchmark scripts and rewrite their tables in docs/benchmarks.md.

Each script's output replaces the text between ``<!-- bench:NAME -->`` and
``<!-- /bench:NAME -->``; a section without markers is appended. The prose around the
markers is kept. ``python bench/update_docs.py [NAME...]`` reruns only those;
``NAME=FILE`` takes a saved run's output from FILE instead of running the script (for
the long ones, run beside other work).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
SECTIONS = {  # name: (title for a new section, command)
    "render": ("Renderer speed and memory (`bench/render.py`)", ["bench/render.py"]),
    "render_accuracy": ("Split-sum accuracy (`bench/render_accuracy.py`)", ["bench/render_accuracy.py"]),
    "models": ("Networks (`bench/models.py`)", ["bench/models.py"]),
    "pipeline_shipped": ("The shipped model's capture time (`bench/pipeline.py --shipped`)",
                         ["bench/pipeline.py", "--shipped"]),
    "pipeline": ("Capture time and memory (`bench/pipeline.py`)", ["bench/pipeline.py"]),
    "data": ("Training data (`bench/data.py`)", ["bench/data.py"]),
    "training": ("Training cost (`bench/training.py`)", ["bench/training.py"]),
    "vae_recon": ("VAE reconstruction (`bench/vae_recon.py`)", ["bench/vae_recon.py"]),
    "quality": ("Quality on the real materials (`bench/quality.py`)", ["bench/quality.py", "--colours", "off,detail,photo,local"]),
    "ablations": ("Ablations of Sec. 6.4 (`bench/ablations.py`)", ["bench/ablations.py"]),
    "tileability": ("Tileability of the outputs (`bench/tileability.py`)", ["bench/tileability.py"]),
    "tileable_photos": ("Tileable captures of the real photos (`bench/tileable_photos.py`)",
                        ["bench/tileable_photos.py"]),
    "inputs": ("Bad input and huge photos (`bench/inputs.py`)", ["bench/inputs.py"]),
    "plots": ("Plots (`bench/plots.py`)", ["bench/plots.py"]),  # last: it reads the tables above
}


def replace_section(text: str, name: str, body: str, title: str) -> str:
    begin, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _m: block, text, count=1)
    return text.rstrip() + f"\n\n## {title}\n\n{block}\n"


def main(names: list[str]) -> int:
    saved = dict(n.split("=", 1) for n in names if "=" in n)
    names = [n.split("=", 1)[0] for n in names]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        print(f"unknown sections: {', '.join(unknown)}; choose from {', '.join(SECTIONS)}", file=sys.stderr)
        return 2
    failed = []
    for name in names or list(SECTIONS):
        title, cmd = SECTIONS[name]
        if name in saved:
            DOC.write_text(replace_section(DOC.read_text(), name, Path(saved[name]).read_text(), title))
            print(f"== {name}: from {saved[name]}", flush=True)
            continue
        print(f"== {name}: {' '.join(cmd)}", flush=True)
        proc = subprocess.run([sys.executable, *cmd], cwd=ROOT, capture_output=True, text=True)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            failed.append(name)
            continue
        print(proc.stdout, flush=True)
        DOC.write_text(replace_section(DOC.read_text(), name, proc.stdout, title))
    if failed:
        print(f"failed (their tables were left as they were): {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
