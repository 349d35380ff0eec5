"""Sphinx configuration of the documentation site (``make docs``).

The pages are Markdown (MyST); the API reference is autodoc over the docstrings, which are in
the numpy style (napoleon reads them). The build is strict: ``make docs`` and
``tests/test_docs_site.py`` run it with ``-W -n`` (every warning an error, every
cross-reference checked).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

project = "illusion"
author = "the illusion authors"
copyright = "the illusion authors, MIT licence"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "illusion_docs",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]
# Headings get anchors (``page.md#a-heading``) down to level 4, so links into a page are
# checked like any other reference.
myst_heading_anchors = 4

# Quotes stay as typed: the pages quote code, messages and TOML.
smartquotes = False

nitpicky = True
# The references that do not resolve, each group with why. Everything else must resolve: a
# role to a name that is not documented (a typo, a renamed function) fails the build.
nitpick_ignore_regex: list[tuple[str, str]] = [
    # Objects of other projects (NumPy, pandas, matplotlib, the standard library): the site is
    # built offline (no intersphinx inventories to fetch), so they have no target here.
    (
        r"py:.*",
        r"(numpy|scipy|pandas|matplotlib|gymnasium|dask|collections|warnings|difflib|csv"
        r"|logging|os|pathlib|typing|enum|json|functools|concurrent|multiprocessing|signal)"
        r"(\..*)?",
    ),
    # Roles whose target is split over two lines of the docstring (the target then holds a
    # newline): faults.py, ``Fix.undetermined``; detectors/calibration.py, ``HonestProducer``.
    (r"py:attr", r"illusion\.world\.sensing\.Fix\.\s+undetermined"),
    (r"py:class", r"illusion\.producers\.stealth\.\s+HonestProducer"),
    # Roles to private helpers (``_certify``, ``StealthProducer._no_room``), which the API
    # reference leaves out. To be written as literals (``_certify``) in the docstrings; until
    # then they are text, as they would be as literals.
    (r"py:.*", r"(.*\.)?_[A-Za-z]\w*(\..*)?"),
]
# Roles whose target exists under another path (the docstring names it unqualified from a
# module that does not define it, or through a package that re-exports it), or does not
# exist; each is a change request to its module (the fully qualified target, e.g.
# ``~illusion.errors.InfeasibleError``). Remove an entry once its docstrings are fixed.
nitpick_ignore: list[tuple[str, str]] = [
    ("py:attr", "BoundedSet.excess"),  # receivers/setvalued.py: a parameter, not an attribute
    ("py:attr", "calibration_field"),  # detectors/calibration.py: a detector's, qualify
    # gym_wrappers.py: the docstrings of gymnasium's Wrapper.reset and .step, which the
    # wrappers' methods inherit, refer to gymnasium's own objects (no inventory offline).
    ("py:attr", "env"),
    ("py:attr", "stage"),  # io.py FileSet: no attribute of that name
    ("py:class", "IState"),  # faults.py: ~illusion.istate.IState
    ("py:class", "InfeasibleError"),  # producer.py, stealth.py, qp.py: ~illusion.errors.
    ("py:class", "NumericalError"),  # stealth.py, qp.py: ~illusion.errors.NumericalError
    ("py:class", "ScenarioError"),  # config/scenario.py: ~illusion.errors.ScenarioError
    ("py:class", "ScenarioWarning"),  # config/scenario.py: ~illusion.errors.ScenarioWarning
    ("py:class", "StageConstraint"),  # tracking.py: ~illusion.producers.model.StageConstraint
    ("py:class", "SweepError"),  # sweeps/command.py: ~illusion.sweeps.executors.SweepError
    ("py:class", "x"),  # cli/console.py: ``x`` meant as a literal
    ("py:data", "CALIBRATION_RANGE"),  # world/sensing.py: ~illusion.config.scenario.
    ("py:data", "DETECTOR_COLUMNS"),  # sweeps/summary.py: ~illusion.sweeps.spec.
    ("py:data", "MAX_COORDINATE"),  # config/scenario.py: ~illusion.world.sensing.
    ("py:data", "PRECISION_FRACTION"),  # faults, loop, estimation: ~illusion.world.sensing.
    ("py:data", "SMALLEST_NORMAL"),  # world/sensing.py: ~illusion.world.laws.SMALLEST_NORMAL
    ("py:data", "STATIONARITY_RTOL"),  # solvers/qp.py: no such constant
    ("py:data", "illusion.loop.PRECISION_FRACTION"),  # plausibility.py: world.sensing's
    ("py:func", "illusion.register"),  # studies/roc.py: ~illusion.registry.register
    ("py:func", "illusion.simulate"),  # producer.py: ~illusion.loop.simulate
    ("py:func", "main"),  # cli/__init__.py: ~illusion.cli.app.main
    ("py:func", "run_batch"),  # sweeps/executors.py: ~illusion.sweeps.cases.run_batch
    ("py:meth", "BeliefTracker.first_order"),  # stealth.py: ~illusion.producers.tracker.
    ("py:meth", "BeliefTracker.innovation_factor"),  # stealth.py: the same
    ("py:meth", "KalmanReceiver.itf"),  # fastnoise.py: ~illusion.receivers.kalman.
    ("py:meth", "KalmanReceiver.prediction"),  # producers/tracker.py: the same
    ("py:meth", "KalmanReceiver.reading_from"),  # fastnoise.py, stealth.py: the same
    ("py:meth", "KalmanReceiver.reading_from_shift"),  # stealth.py: the same
    ("py:meth", "Prediction.shift_map"),  # stealth.py: ~illusion.receivers.kalman.Prediction.
    ("py:meth", "Producer.act"),  # limits.py, stealth.py: ~illusion.producers.producer.
    ("py:meth", "Run.load"),  # viz/report.py: ~illusion.run.Run.load
    ("py:meth", "detector_input"),  # detectors/calibration.py: a detector's, qualify
    ("py:meth", "env.step"),  # gymnasium's, as above
    ("py:meth", "illusion.receivers.Receiver.intensity_for"),  # receivers.paper.Receiver's
    ("py:meth", "self.action"),  # gymnasium's, as above
    ("py:meth", "threshold_from"),  # detectors/calibration.py: a detector's, qualify
]

# ``ILLUSION_DOCS_ALL_REFS=1 make docs`` lists every reference the two lists above let pass
# (the objects of other projects still pass): what is left to fix in the docstrings.
if os.environ.get("ILLUSION_DOCS_ALL_REFS"):
    nitpick_ignore = []
    nitpick_ignore_regex = nitpick_ignore_regex[:1]

autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings give the types (with shapes); hints would repeat
autodoc_default_options = {"members": True, "ignore-module-all": True}
# napoleon reads the numpy-style sections. The types of Parameters, Returns and Attributes are
# prose (``(n, 2) array``, ``float or None``), kept as text (illusion_docs turns an attribute's
# ``:type:`` into text too); the roles in the text are the references checked.
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_param = False
napoleon_use_rtype = False
napoleon_use_ivar = False
napoleon_preprocess_types = False

html_theme = "alabaster"
html_title = "illusion"
html_theme_options = {
    "page_width": "1280px",
    "sidebar_width": "250px",
    "body_max_width": "none",
    "description": "Sensor-induced illusions on robotic agents",
}
html_static_path: list[str] = []
