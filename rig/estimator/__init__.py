"""The live estimator the controllers import: a verified model version in, estimates out.

:class:`LiveEstimator` (one target, ``live.py``), :class:`EstimatorBank` and :func:`load_all`
(every target in one call, a session's calibrated versions, ``bank.py``) and the
:class:`Estimate` both return. Beside them: the artifact and its manifest (``artifact.py``,
``manifest.py``), the network in numpy (``mlp.py``) and its compiled pass (``_native.c``), the
scalar fast path, the streaming front end and the session calibration. Numpy only.
See docs/artifacts.md ("Loading on the rig") and docs/session_calibration.md.
"""

from rig.estimator.bank import EstimatorBank, load_all, session_estimators
from rig.estimator.live import Estimate, LiveEstimator, UncalibratedEstimate

__all__ = [
    "Estimate",
    "EstimatorBank",
    "LiveEstimator",
    "UncalibratedEstimate",
    "load_all",
    "session_estimators",
]
