"""The studies: how accurate the Fresnel approximations are, and what a wrong model does to
the parameters a fit recovers.

* :mod:`~fresnelfit.studies.accuracy`: :func:`fresnel_accuracy` and
  :func:`conductor_accuracy`, the error of each approximation against the exact reflectance
  (dense sampling, Simpson quadrature, float64), behind ``fresnelfit study`` and the demo;
* :mod:`~fresnelfit.studies.bias` (imported on demand, as :mod:`fresnelfit.fit` is):
  :func:`~fresnelfit.studies.bias.model_bias`, images rendered with one model and fitted with
  another (:func:`fresnelfit.fit.fit_batch`), behind ``docs/model_bias.md``.
"""

from . import accuracy as accuracy
from .accuracy import DIELECTRIC_MODELS as DIELECTRIC_MODELS
from .accuracy import SIDES as SIDES
from .accuracy import AccuracyStudy as AccuracyStudy
from .accuracy import ModelError as ModelError
from .accuracy import conductor_accuracy as conductor_accuracy
from .accuracy import fresnel_accuracy as fresnel_accuracy
from .accuracy import plot as plot
from .accuracy import simpson as simpson

__all__ = accuracy.__all__
