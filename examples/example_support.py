"""What the example scripts share: the import path, the arguments, and saving a picture.

Each example runs from a checkout (`.venv/bin/python examples/NAME.py`), finds the repository's
packages and kernel cache, and writes a PNG (and, with --exr, the EXR beside it).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPOSITORY))
os.environ.setdefault("WARP_CACHE_PATH", str(REPOSITORY / ".warp_cache"))


def example_arguments(doc: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", default="bruneton", help="table sizes: bruneton (default) or small")
    parser.add_argument("--out", type=Path, default=REPOSITORY / "examples" / "images")
    parser.add_argument("--exr", action="store_true", help="keep the EXR files beside the PNGs")
    return parser.parse_args()


def save(result, out: Path, name: str, keep_exr: bool, exposure: float | None = None) -> Path:
    """The PNG preview in `out` (and the EXR beside it with keep_exr); returns the PNG's path."""
    from render.image import write_render

    out.mkdir(parents=True, exist_ok=True)
    if keep_exr:
        png, exposure = write_render(out / f"{name}.exr", result, exposure)
    else:
        with tempfile.TemporaryDirectory() as temporary:
            written, exposure = write_render(Path(temporary) / f"{name}.exr", result, exposure)
            png = Path(shutil.move(str(written), out / f"{name}.png"))
    print(f"{png}  (exposure {exposure:.4g}, {result.rgb.shape[1]}x{result.rgb.shape[0]})")
    return png
