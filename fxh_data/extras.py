"""The optional dependencies ("extras" of ``pip install 'fxh[…]'``) of the modules fxh imports
only where a command needs them, and the one line that says which extra to install when one is
missing. The extras themselves are declared in pyproject.toml; this table follows them."""

from __future__ import annotations

# top-level module name → the extras that install it (pyproject.toml), the most usual first
EXTRAS_OF_MODULE: dict[str, tuple[str, ...]] = {
    "torch": ("model", "torch"),
    "transformers": ("model",),
    "safetensors": ("model",),
    "matplotlib": ("model", "preview"),
    "OpenEXR": ("exr",),
    "pxr": ("usd",),
    "pyrender": ("preview",),
    "imageio_ffmpeg": ("preview",),
    "PIL": ("preview",),
    "numba": ("eval",),
    "av": ("livelink",),
}
CPU_TORCH = "pip install torch --index-url https://download.pytorch.org/whl/cpu"


def missing_extra(exc: ModuleNotFoundError, prefer: str) -> str | None:
    """The line for a missing optional module (``exc.name``, its dotted name): which module, and
    the ``pip install`` of the extra that brings it — ``prefer`` (the failing command's own
    extra) where several do. None when the module is no optional one (a broken install or a bug
    of fxh's: the caller lets the exception through)."""
    module = (exc.name or "").split(".")[0]
    extras = EXTRAS_OF_MODULE.get(module)
    if extras is None:
        return None
    chosen = prefer if prefer in extras else extras[0]
    hint = f" (torch's CPU-only build, without CUDA: first {CPU_TORCH})" if module == "torch" else ""
    return f"needs {module}, which is not installed: pip install 'fxh[{chosen}]'{hint}"
