"""What every model file of :mod:`dmpkit.learning` shares: ``save`` through :func:`dmpkit.save`."""

from __future__ import annotations

__all__ = ["ModelFile", "check_covariances"]


class ModelFile:
    """Mixin for models with ``to_dict`` registered in :mod:`dmpkit.modelformat`."""

    def save(self, path, *, overwrite: bool = False) -> None:
        """Write the model as JSON (:func:`dmpkit.save`: never replaces a file unless
        ``overwrite=True``; written to a temporary name and moved into place)."""
        from ..io import save

        save(self, path, overwrite=overwrite)


def check_covariances(cov, name: str, *, definite: bool = True, rtol: float = 1e-9):
    """Reject covariance matrices (..., D, D) of a model file that are not symmetric and
    positive definite (``definite``) or semi-definite.

    Symmetric: ``|C - C^T| <= rtol max|C|``. Definite: a Cholesky factorization exists;
    semi-definite: the smallest eigenvalue is at least ``-rtol`` times the largest magnitude.
    Raises :class:`~dmpkit.errors.ModelFormatError` naming ``name`` and the entry.
    """
    import numpy as np

    from ..errors import ModelFormatError

    cov = np.asarray(cov, dtype=float)
    stack = cov.reshape((-1,) + cov.shape[-2:])
    lead = cov.shape[:-2]
    for flat, c in enumerate(stack):
        where = name + "".join(f"[{i}]" for i in np.unravel_index(flat, lead)) if lead else name
        size = float(np.max(np.abs(c))) if c.size else 0.0
        gap = np.abs(c - c.T)
        if np.max(gap, initial=0.0) > rtol * size:
            i, j = np.unravel_index(np.argmax(gap), gap.shape)
            raise ModelFormatError(
                f"{where} is not symmetric: entry [{i}][{j}] = {float(c[i, j])!r}, [{j}][{i}] = {float(c[j, i])!r}"
            )
        diag = np.diagonal(c)
        bad = np.flatnonzero(diag <= 0 if definite else diag < 0)
        if bad.size:
            i = int(bad[0])
            word = "positive" if definite else "non-negative"
            raise ModelFormatError(
                f"{where} is not a covariance: its diagonal entry [{i}][{i}] = {float(diag[i])!r} "
                f"must be {word}"
            )
        sym = 0.5 * (c + c.T)
        if definite:
            try:
                np.linalg.cholesky(sym)
                continue
            except np.linalg.LinAlgError:
                pass
        low = float(np.linalg.eigvalsh(sym)[0])
        if definite or low < -rtol * size:
            word = "positive definite" if definite else "positive semi-definite"
            raise ModelFormatError(f"{where} is not {word} (smallest eigenvalue {low!r})")
