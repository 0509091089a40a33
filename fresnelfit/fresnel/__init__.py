r"""Fresnel reflectance: exact dielectric and conductor formulas, their approximations, and the
models that carry their parameters.

The formulas are functions of arrays (:mod:`fresnelfit.fresnel.formulas`: :func:`exact`,
:func:`schlick`, :func:`conductor`, ...); the models (:mod:`fresnelfit.fresnel.models`:
:class:`Dielectric`, :class:`Schlick`, :class:`Conductor`, ...) are ``equinox`` Modules whose
parameters are pytree leaves, called as ``model(cos)``; :data:`MODELS` names every model once,
for files, the command line, the studies and the GLSL layer.  Both are importable from here.

Conventions (the same everywhere in fresnelfit):

* ``cos_theta`` is the cosine of the angle between the surface normal and the direction of the
  incident light, measured on the side the light comes from; it lies in ``[0, 1]``
  (1 = normal incidence, 0 = grazing).  Back-facing configurations are the caller's business:
  flip the normal and swap ``ior`` and ``ior_outside``.
* ``ior`` is the (absolute) refractive index of the medium the light would enter (``n_t``; for
  a metal the real part of its complex index ``ior + i k``) and ``ior_outside`` that of the
  medium it comes from (``n_i``, default 1: vacuum or air).  ``eta`` is always the *relative*
  IOR ``ior / ior_outside`` (:func:`fresnelfit.shading.refract`, :attr:`Dielectric.eta`,
  :func:`diffuse_reflectance`).  A relative IOR below 1 (light leaving glass or water)
  is valid; beyond the critical angle the light is totally internally reflected and the
  reflectance is exactly 1.
* Reflectances are fractions of incident power in ``[0, 1]``; for unpolarized light they are the
  mean of the s- and p-polarized reflectances.

Every function broadcasts its arguments (NumPy rules), computes in float32 unless an argument is
a float64 array and ``jax_enable_x64`` is on, and is differentiable in every argument with finite
gradients on the whole closed domain: ``cos_theta`` exactly 0 and 1, relative IOR exactly 1, and
both sides of the critical angle.  (At exactly the critical angle the one-sided derivative of
the exact reflectance is infinite; the returned gradient there is that of the totally reflecting
side, 0.)  Square roots and divisions are sanitised *before* they are evaluated, so no NaN
reaches a gradient.

Invalid arguments raise ``ValueError`` when the values are concrete (NumPy arrays, Python
numbers, JAX arrays outside ``jit``): IORs and extinction coefficients must be at most
``MAX_IOR`` (``1e6``: beyond it the formulas' intermediate terms leave float32's range), and
arguments whose shapes do not broadcast are named.  Under a JAX transformation the checks
cannot run; there ``cos_theta`` is clamped to ``[0, 1]`` and the result is NaN wherever an IOR
is ``<= 0``, an extinction coefficient is negative, or ``r0`` is outside its range.
"""

from . import formulas as formulas
from . import models as models
from .formulas import F82_COS as F82_COS
from .formulas import MAX_IOR as MAX_IOR
from .formulas import brewster_cos as brewster_cos
from .formulas import conductor as conductor
from .formulas import critical_cos as critical_cos
from .formulas import diffuse_reflectance as diffuse_reflectance
from .formulas import exact as exact
from .formulas import exact_sp as exact_sp
from .formulas import f82_tint as f82_tint
from .formulas import f82_tint_from_conductor as f82_tint_from_conductor
from .formulas import ior_from_r0 as ior_from_r0
from .formulas import lazanyi as lazanyi
from .formulas import r0_from_ior as r0_from_ior
from .formulas import schlick as schlick
from .formulas import schlick_ior as schlick_ior
from .models import MODELS as MODELS
from .models import AbstractFresnel as AbstractFresnel
from .models import Conductor as Conductor
from .models import ConstantFresnel as ConstantFresnel
from .models import Dielectric as Dielectric
from .models import F82Tint as F82Tint
from .models import Schlick as Schlick
from .models import SchlickTransmitted as SchlickTransmitted
from .models import from_name as from_name

__all__ = [*formulas.__all__, *models.__all__]
