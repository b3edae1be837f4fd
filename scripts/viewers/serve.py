"""A tileset opened by two independent 3D Tiles readers: CesiumJS in headless Chromium
(``cesium_views.js``, screenshots of views nearer and nearer) and loaders.gl's 3D Tiles loader
in Node (``loadersgl_read.js``, every tile's content parsed). Both read it over HTTP from a
server on the loopback address that this module runs; the Node modules are in
build/tiles-readers and Chromium is Debian's chromium-headless-shell, or where there is none
(Ubuntu, whose Chromium is a snap) the headless shell of npm's @sparticuz/chromium unpacked into
build/chromium (scripts/bootstrap.sh).

Used by tests/test_outputs.py, and to make the README's picture (docs/cesium_views.jpg: the
globe, the root tile from afar, the leaves from near, the block by LiDAR class):

    .venv/bin/python scripts/viewers/serve.py TILESET_DIR OUT_DIR
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
MODULES = os.path.join(REPO, "build", "tiles-readers", "node_modules")
CESIUM_BUILD = os.path.join(MODULES, "cesium", "Build", "Cesium")
GLOBE_M = 2.5e6  # the README's picture of where on Earth
CLASSES_M = 150.0  # ... and of the block by class, from this far
# CesiumJS draws a tile's children once its screen-space error, geometric error x the
# picture's height / (distance x 2 tan(vertical fov / 2)), passes 16 pixels: with the page's
# 1024 x 640 picture and Cesium's 60 degree fov (the horizontal one, the wider), a metre of
# error is refined nearer than this many metres
TAN_HALF_FOVY = math.tan(math.radians(30)) * 640 / 1024
METRES_PER_ERROR = 640 / (2 * TAN_HALF_FOVY) / 16


class _Quiet(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map,
                      ".glb": "model/gltf-binary", ".json": "application/json",
                      ".wasm": "application/wasm", ".js": "text/javascript"}

    def log_message(self, *args):  # the readers report what failed
        pass


@contextlib.contextmanager
def served(tileset_dir: str):
    """The base URL of a loopback server of: the Cesium page at /, Cesium's build at /cesium/
    and the tileset at /tileset/."""
    with tempfile.TemporaryDirectory(prefix="mpirecon-viewer-") as root:
        shutil.copy(os.path.join(HERE, "cesium_page.html"), os.path.join(root, "index.html"))
        os.symlink(CESIUM_BUILD, os.path.join(root, "cesium"))
        os.symlink(os.path.abspath(tileset_dir), os.path.join(root, "tileset"))
        handler = functools.partial(_Quiet, directory=root)
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            yield f"http://127.0.0.1:{server.server_address[1]}/"
        finally:
            server.shutdown()
            server.server_close()


# the browsers cesium_views.js looks for, in its order
BROWSERS = ("/usr/bin/chromium-headless-shell",
            os.path.join(os.path.dirname(os.path.dirname(HERE)), "build", "chromium", "chromium"))


def _node(script: str, *args: str, timeout: float) -> dict:
    # the venv's Node first, where scripts/bootstrap.sh put one (the system's is too old)
    node = shutil.which("node", path=os.pathsep.join([os.path.dirname(sys.executable),
                                                      os.environ.get("PATH", "")])) or "node"
    proc = subprocess.run([node, os.path.join(HERE, script), *args], capture_output=True,
                          text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{script} failed ({proc.returncode}): {proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def cesium_views(tileset_dir: str, out_dir: str, ranges=None, globe_m: float = 0,
                 timeout: float = 900, classes_m: float = 0) -> dict:
    """CesiumJS's views of the tileset (see cesium_views.js) from ``ranges`` metres (default
    lod_ranges), screenshots in ``out_dir``; with ``globe_m``, a picture of the globe from
    that far first; with ``classes_m``, a view from that far styled by class, and plain."""
    if not os.environ.get("MPIRECON_CHROMIUM") and not any(os.path.exists(p) for p in BROWSERS):
        raise RuntimeError("no headless Chromium for CesiumJS: scripts/bootstrap.sh installs "
                           "Debian's chromium-headless-shell, or where there is none (Ubuntu) "
                           "unpacks npm's @sparticuz/chromium into build/chromium (x86_64); "
                           "MPIRECON_CHROMIUM names another")
    if ranges is None:
        with open(os.path.join(tileset_dir, "tileset.json")) as fh:
            ranges = lod_ranges(json.load(fh))
    with served(tileset_dir) as url:
        return _node("cesium_views.js", url, out_dir, json.dumps(list(ranges)), str(globe_m),
                     str(classes_m), timeout=timeout)


def lod_ranges(tileset: dict) -> list[float]:
    """Four camera distances from the root's middle, far to near: the first two see the root
    tile coarse enough to draw (its error under half and 0.8 of Cesium's threshold, even at
    the nearest point of its box), the last two see it too coarse (twice and four times the
    threshold, even at its middle)."""
    root = tileset["root"]
    radius = float(sum(h * h for h in (root["boundingVolume"]["box"][i] for i in (3, 7, 11)))
                   ** 0.5)
    refined = root["geometricError"] * METRES_PER_ERROR
    return [radius + 2.0 * refined, radius + 1.25 * refined, refined / 2, refined / 4]


def loaders_gl_read(tileset_dir: str, timeout: float = 300) -> dict:
    """loaders.gl's reading of the tileset (see loadersgl_read.js)."""
    with served(tileset_dir) as url:
        return _node("loadersgl_read.js", url + "tileset/tileset.json", timeout=timeout)


# the class colours of cesium_page.html's BY_CLASS, as a lit pixel of each shows: its own
# channel well above the two others
CLASS_COLOURS = {"building": 0, "ground": 1, "vegetation": 2}


def class_fractions(picture: str) -> dict:
    """The share of a picture's pixels in each BY_CLASS colour (its channel over 80, at least
    3 times each other one: shading dims a colour, never mixes it)."""
    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(picture).convert("RGB"), dtype=np.int32)
    out = {}
    for name, channel in CLASS_COLOURS.items():
        own = rgb[..., channel]
        others = np.delete(rgb, channel, axis=2)
        out[name] = float(((own > 80) & (own >= 3 * others.max(axis=2) + 1)).mean())
    return out


def drawn_fraction(with_tileset: str, without: str) -> float:
    """The share of a screenshot's pixels that the tileset changed."""
    import numpy as np
    from PIL import Image

    a = np.asarray(Image.open(with_tileset).convert("RGB"), dtype=np.int16)
    b = np.asarray(Image.open(without).convert("RGB"), dtype=np.int16)
    return float((np.abs(a - b).max(axis=2) > 8).mean())


def main(argv) -> int:
    tileset_dir, out_dir = argv
    read = loaders_gl_read(tileset_dir)
    print(f"loaders.gl: {len(read['tiles'])} tiles, {read['vertices']:,} vertices, "
          f"{read['triangles']:,} triangles")
    seen = cesium_views(tileset_dir, out_dir, globe_m=GLOBE_M, classes_m=CLASSES_M)
    print(f"CesiumJS: tileset at {seen['lat']:.5f} N {seen['lon']:.5f} E, "
          f"{seen['height']:.1f} m, radius {seen['radius']:.1f} m; failures {seen['failures']}")
    print(f"{'range m':>9} {'pixels drawn':>12}  tiles drawn")
    for view in seen["views"]:
        share = drawn_fraction(view["screenshot"], view["without"])
        print(f"{view['range']:9.1f} {share:12.1%}  {' '.join(view['drawn'])}")
    print(f"by class: {class_fractions(seen['classes']['screenshot'])} of the pixels "
          f"(plain: {class_fractions(seen['plain']['screenshot'])})")
    picture = os.path.join(out_dir, "views.jpg")
    side_by_side([seen["globe"], seen["views"][0]["screenshot"],
                  seen["views"][2]["screenshot"], seen["classes"]["screenshot"]], picture)
    print(f"the README's picture: {picture}")
    return 0


def side_by_side(pictures, path: str, width: int = 560) -> None:
    """The pictures in a row, each ``width`` pixels wide, as a JPEG."""
    from PIL import Image

    shown = [Image.open(p).convert("RGB") for p in pictures]
    shown = [im.resize((width, round(im.height * width / im.width))) for im in shown]
    row = Image.new("RGB", (sum(im.width for im in shown) + 8 * (len(shown) - 1),
                            max(im.height for im in shown)), "white")
    x = 0
    for im in shown:
        row.paste(im, (x, 0))
        x += im.width + 8
    row.save(path, quality=85)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
