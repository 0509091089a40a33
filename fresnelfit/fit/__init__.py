r"""Fitting a material to images with optimistix: Fresnel (IOR, R0, a conductor's IOR and k), the
Phong exponent and the albedos, with uncertainties.

    result = fit.fit(images, mesh, cameras, environment, guess, free=("ior", "exponent", "kd"))
    result.params["ior"], result.stderr["ior"], result.converged

**The model.**  Each view's image is the render pipeline's stages on the view's samples
(:func:`fresnelfit.render.view_samples` once: the geometry and cameras are known, only the
material is fitted; then :func:`~fresnelfit.render.shade` and
:func:`~fresnelfit.render.resolve` at each iteration) with the ``shader`` class
(:class:`~fresnelfit.shading.Coated` or :class:`~fresnelfit.shading.Plastic`) of the material;
``environment`` is a :class:`~fresnelfit.lighting.Environment`.  Only the covered samples are
shaded (:func:`~fresnelfit.render.covered`), and an exact
Phong sum is tabulated once at their reflection directions for the exponents within a factor
of 2 of the start (:meth:`~fresnelfit.lighting.Environment.with_lookups`: a
:class:`~fresnelfit.prefilter.SpectralTable` for exponents from 4 to a few thousand, whose
cost per sample is its band count whatever the map's size, else a
:class:`~fresnelfit.prefilter.PhongTable` up to :data:`fresnelfit.lighting.TABLE_BYTES`); a
solve that ends outside that range is tabulated again there and continued.  The residual is
``sqrt(weight) * (image - observed)`` over every pixel, channel and view (pixels outside the
mask have weight 0), or its Huber version ``sign(r) sqrt(2 huber(r))`` with
``loss=Huber(delta)`` (written as ``r`` itself within ``delta``, so that it is differentiable
at 0); ``loss=L2()`` is the default.  The
residual is divided by the weighted images' RMS, computed in float64: radiance in units of
1e-30 to 1e30 converges alike.

**Parameters.**  ``free`` names leaves of the initial ``material``: ``"kd"``, ``"ks"``,
``"exponent"`` (the material must be glossy), and those of its Fresnel model: ``"ior"``
(``Dielectric``, ``SchlickTransmitted``, ``Conductor``), ``"r0"`` (``Schlick``) and ``"k"``
(``Conductor``).  Each is optimised through a bijection onto its valid range and reported in
natural units: ``ior = ior_outside + e^u`` (so ``ior > ior_outside``), ``r0``, ``kd`` and
``ks`` in ``(0, 1)`` by a logistic, ``exponent``, a conductor's ``ior`` and ``k`` ``= e^u``.
A per-channel leaf
(``kd`` of shape ``[C]``) is fitted per channel.

**Solvers.**  The residual follows optimistix's contract, ``fn(params, args)`` with the data in
``args``.  The default is ``optimistix.LevenbergMarquardt``; any optimistix least-squares
solver (``Dogleg``, ``GaussNewton``, ...) or minimiser (``BFGS``, ...; it minimises half the
sum of squares) can be passed; the arrays it holds (``GaussNewton``'s learning rate) are
arguments of the compiled steps, its other fields static.  Iterations run one compiled step
at a time, so the loss of every iteration is kept and ``progress`` can show it.

**Uncertainty, identifiability, goodness of fit** (:mod:`fresnelfit.fit._stats`).  At the
solution, ``Cov_u = s^2 (J^T J)^{-1}`` (Gauss-Newton; ``J`` the Jacobian in the unconstrained
parameters, ``s^2 = RSS / (n - p)``), mapped to natural units through the bijections'
derivatives.  ``stderr`` is the square root of its diagonal.  A parameter the images do not
constrain (a zero Jacobian column, or a share in a direction they constrain 1e4 times less than
the best) is listed in ``unidentified``, with an infinite ``stderr``: the fit knows nothing of
it.  ``misfit`` compares the residual with the images' noise, estimated from the images alone:
about 1 when the model explains them, more when it does not; a fit warns above 1.2, or above
what the noise alone reaches on a small view (1.38 at 16^2: measured in ``_stats``), and
``warnings`` says so in words.  The intervals are first-order: they are right when the noise
is Gaussian, the model is right and the fit is well determined (tests check their coverage).

**Where it lives.**  ``_problem`` (the data of a fit: the covered samples, the residual, the
memory estimate, the solver's static parts), ``_params`` (parameters and their bijections, the
checks of the inputs), ``_solve`` (:func:`fit` and its compiled steps), ``_stats``
(uncertainty, identifiability, goodness of fit), ``_batch`` (:func:`fit_batch`).
"""

from ._batch import BatchFitResult, fit_batch
from ._problem import FREE, L2, SAMPLE_BUCKET, Huber
from ._solve import FitResult, fit
from ._stats import STATIONARY_COSINE

__all__ = [
    "FREE",
    "L2",
    "SAMPLE_BUCKET",
    "STATIONARY_COSINE",
    "BatchFitResult",
    "FitResult",
    "Huber",
    "fit",
    "fit_batch",
]
