"""Session report benchmark: the report of a 60 s and a 10-minute session at 200 Hz.

    python benchmarks/bench_report.py [--runs 3]

For each length, the median wall time of: the report's data (``build_report``: meta.json, the log's
range of motion, the files' hashes), the three figures (drawn from the log, decimated), the PDF and
the HTML from them, signing (data, figures, PDF, the stored files and the record; figures not
cached), and the whole ``airgait report SESSION --pdf`` process. Prints the load average beside it
(the machine is shared). A clinician waits for these on the server: a draft page within a few
seconds is the aim.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _median(runs: int, func) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    from app import reports
    from app.reports import figures as figures_module
    from app.reports.figures import draw_figures
    from app.reports.html import render_html
    from app.reports.pdf import render_pdf

    root = Path(tempfile.mkdtemp(prefix="bench_report_"))
    try:
        for seconds in (60, 600):
            name = f"s{seconds}"
            subprocess.run([sys.executable, "-m", "app.cli", "simulate", "--trajectory", "sine", "--frequency", "0.5",
                            "--duration", str(seconds), "--out", str(root), "--name", name], check=True,
                           capture_output=True)
            folder = root / name
            reports.build_report(folder)  # imports (matplotlib, ReportLab, the server's progress) once
            data = reports.build_report(folder)
            t_data = _median(args.runs, lambda: reports.build_report(folder))

            def fresh_figures():
                figures_module._CACHE.clear()
                return draw_figures(folder, data)

            figs = fresh_figures()
            t_fig = _median(args.runs, fresh_figures)
            t_pdf = _median(args.runs, lambda: render_pdf(data, figs))
            t_html = _median(args.runs, lambda: render_html(data, figs))

            def sign():
                shutil.rmtree(folder / "reports", ignore_errors=True)
                figures_module._CACHE.clear()
                reports.sign_report(folder, ("bench", ""), "reviewed")

            t_sign = _median(args.runs, sign)
            out = root / f"{name}.pdf"
            shutil.rmtree(folder / "reports", ignore_errors=True)
            t_cli = _median(args.runs, lambda: subprocess.run(
                [sys.executable, "-m", "app.cli", "report", str(folder), "--pdf", str(out)], check=True,
                capture_output=True))
            print(f"{seconds:4d} s session ({data['session']['log_rows']} rows): data {t_data:.2f} s, figures "
                  f"{t_fig:.2f} s, PDF {t_pdf:.2f} s ({out.stat().st_size / 1e3:.0f} kB), HTML {t_html:.3f} s, "
                  f"sign {t_sign:.2f} s, `airgait report --pdf` process {t_cli:.2f} s  (load {os.getloadavg()[0]:.1f})")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
