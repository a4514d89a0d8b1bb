"""Reports: what ``casmm reproduce``, ``casmm report`` and ``casmm bench`` write, and the check that a
regeneration left the numbers unchanged.

* :mod:`casmm.report.reproduce` — the Section 4 study into results/ (Table 6, fidelity, figures,
  README) and its run cache;
* :mod:`casmm.report.model_report` — the model report (readings, M(q0), initial tip);
* :mod:`casmm.report.plots` — Figures 3-6 and :func:`~casmm.report.plots.save_figure` (atomic);
* :mod:`casmm.report.readme_text` — the text of results/README.md;
* :mod:`casmm.report.bench` — benchmarks.md (``make bench``);
* :mod:`casmm.report.compare` — results/ against a git revision or a folder, bit for bit.

Import from the submodules: two of them share their name with their main function
(``model_report``, ``reproduce``), so this package re-exports nothing, and importing it loads
neither CasADi nor matplotlib (``compare`` needs only the standard library).
"""

__all__: list[str] = []
