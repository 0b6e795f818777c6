"""Time and size of the inline animation player, against matplotlib's ``to_jshtml`` on the same animation.

Run from the repository root::

    python benchmarks/animation.py [--runs 3] [--kernel] [--json PATH]

The animation is the one the notebook's last cell shows, ``quadrotor_2025.animate_robot(plan.z, plan.u)``:
the 2025 looping (0 <= u <= 10 N, y >= 0), 10 s at 25 Hz, one frame per step on the handout's +-4 m axes
(251 frames), and the same with ``max_frames=80``.  For each, ``--runs`` times, interleaved:

* old: ``make_animation`` then matplotlib's ``to_jshtml`` (every frame drawn whole, twice: once by the
  animation, once by ``savefig``; PNG with an alpha channel), made offline as ``player_html`` was;
* new: ``make_animation`` then ``quadrotor.player_html`` (what does not move drawn once and restored,
  lossless PNG with a palette).

It prints the median seconds and the page sizes (the HTML stored in an executed notebook), the ratios
new / old, and whether every frame of the new page has the pixels of the old one.  ``--kernel`` also times
the cell ``quadrotor_2025.animate_robot(z, u)`` in a fresh Jupyter kernel (nbclient), what a student waits
for (new way only; the old one is the ``old`` column plus the same overhead).
"""
from __future__ import annotations

import argparse
import base64
import io
import json
import os
import platform
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import ilqr  # noqa: E402
import quadrotor  # noqa: E402
import quadrotor_2025  # noqa: E402
from planar_quadrotor import editions  # noqa: E402

FRAME = re.compile(r'frames\[(\d+)\] = "data:image/png;base64,(.*?)"\n', re.DOTALL)


def looping():
    """The 2025 looping with the bonus constraint, as the notebook plans it: ``z (6, 251)``, ``u (2, 250)``."""
    ground = [-np.inf, -np.inf, 0.0, -np.inf, -np.inf, -np.inf]
    plan = ilqr.solve(np.zeros(6), cost=quadrotor_2025.looping_cost(), u_min=0.0, u_max=10.0, z_min=ground)
    return plan.z, plan.u


def animation(z, u, max_frames):
    """The animation ``quadrotor_2025.animate_robot(z, u, max_frames=...)`` shows."""
    return quadrotor.make_animation(z, u, dt=quadrotor_2025.DT, max_frames=max_frames,
                                    length=quadrotor_2025.LENGTH, limits=editions.HANDOUT_LIMITS)


def old_player(anim):
    """``player_html`` before: matplotlib's ``to_jshtml``, the remote icon font replaced by plain characters."""
    return quadrotor._REMOTE_ICON_FONT.sub("", anim.to_jshtml()) + \
        f'<style type="text/css">{quadrotor.PLAYER_CSS}</style>'


def timed(make_page, z, u, max_frames):
    started = time.perf_counter()
    anim = animation(z, u, max_frames)
    page = make_page(anim)
    seconds = time.perf_counter() - started
    plt.close(anim._fig)
    return seconds, page


def frames(page):
    from PIL import Image

    return [np.asarray(Image.open(io.BytesIO(base64.b64decode(data.replace("\\\n", "").replace("\n", ""))))
                       .convert("RGB")) for _, data in FRAME.findall(page)]


def kernel_seconds(z, u, runs):
    """Seconds of the cell ``quadrotor_2025.animate_robot(z, u)`` in a fresh kernel, each run; its output size."""
    import nbclient
    import nbformat

    with tempfile.TemporaryDirectory() as folder:
        np.savez(Path(folder) / "plan.npz", z=z, u=u)
        setup = (f"import sys\nsys.path.insert(0, {str(ROOT)!r})\nimport numpy as np\nimport quadrotor_2025\n"
                 f"plan = np.load({str(Path(folder) / 'plan.npz')!r}); z, u = plan['z'], plan['u']")
        cells = [nbformat.v4.new_code_cell(setup)] + [nbformat.v4.new_code_cell("quadrotor_2025.animate_robot(z, u)")
                                                      for _ in range(runs)]
        nb = nbformat.v4.new_notebook(cells=cells)
        client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=600)
        seconds = []
        with client.setup_kernel():
            client.execute_cell(nb.cells[0], 0)
            for index in range(1, len(cells)):
                started = time.perf_counter()
                client.execute_cell(nb.cells[index], index)
                seconds.append(time.perf_counter() - started)
        size = len(json.dumps(nb.cells[1].outputs))
    return seconds, size


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each way (the median is reported)")
    parser.add_argument("--kernel", action="store_true", help="also time the cell in a fresh Jupyter kernel")
    parser.add_argument("--json", type=Path, help="write the numbers there")
    args = parser.parse_args(argv)

    z, u = looping()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {load:.2f}; "
          f"Python {platform.python_version()}, matplotlib {matplotlib.__version__}; {args.runs} runs each")
    print(f"{'frames':>6} | {'old [s]':>8} | {'new [s]':>8} | {'new/old':>7} | {'old [MB]':>8} | {'new [MB]':>8} | "
          f"{'new/old':>7} | same pixels")
    rows = []
    for max_frames in (None, 80):
        old_s, new_s = [], []
        for _ in range(args.runs):
            seconds, old = timed(old_player, z, u, max_frames)
            old_s.append(seconds)
            seconds, new = timed(quadrotor.player_html, z, u, max_frames)
            new_s.append(seconds)
        before, after = frames(old), frames(new)
        same = len(before) == len(after) and all(np.array_equal(a, b) for a, b in zip(before, after))
        row = dict(frames=len(after), old_s=statistics.median(old_s), new_s=statistics.median(new_s),
                   old_mb=len(old.encode()) / 1e6, new_mb=len(new.encode()) / 1e6, same_pixels=same,
                   old_runs_s=old_s, new_runs_s=new_s)
        rows.append(row)
        print(f"{row['frames']:>6} | {row['old_s']:8.2f} | {row['new_s']:8.2f} | {row['new_s'] / row['old_s']:7.3f} | "
              f"{row['old_mb']:8.2f} | {row['new_mb']:8.2f} | {row['new_mb'] / row['old_mb']:7.3f} | "
              f"{'yes' if same else 'NO'} ({len(after)}/{len(before)})")
    report = dict(machine=platform.platform(), cpus=os.cpu_count(), load=load, runs=args.runs, rows=rows)
    if args.kernel:
        seconds, size = kernel_seconds(z, u, args.runs)
        report["kernel"] = dict(cell_s=seconds, median_s=statistics.median(seconds), output_mb=size / 1e6)
        each = ", ".join(f"{s:.2f}" for s in seconds)
        print(f"in a Jupyter kernel, quadrotor_2025.animate_robot(z, u) (251 frames): median "
              f"{statistics.median(seconds):.2f} s over {len(seconds)} cells ({each}); "
              f"the cell's output {size / 1e6:.2f} MB")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return report


if __name__ == "__main__":
    main()
