"""`make eval`: the dissertation's chapter-8 experiments re-run in the simulated world.

Each experiment is a module with ``run(settings: EvalSettings, out_dir: Path) -> Section``; the
report (``report.py``) joins the sections into ``out_dir/report.md`` with their plots and numbers.
"""
