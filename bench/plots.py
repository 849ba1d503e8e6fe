"""Writing the bench's figures (matplotlib, headless)."""
from __future__ import annotations

from bench.errors import BenchError


def save_figure(fig, path, dpi: int = 120) -> None:
    """Save ``fig`` as ``path`` (PNG by its suffix) and close it.

    A path that cannot be written is a :class:`BenchError` naming it, not a traceback.
    """
    import matplotlib.pyplot as plt

    try:
        fig.savefig(path, dpi=dpi)
    except OSError as exc:
        raise BenchError(f"cannot write the figure {path}: {exc}") from None
    finally:
        plt.close(fig)


def finish_figure(fig, axes, path, legend_fontsize=None, dpi: int = 120) -> None:
    """The bench's figure finish: a light grid on every axis (and its legend in
    ``legend_fontsize`` if given), a tight layout, then :func:`save_figure`."""
    for ax in axes:
        ax.grid(alpha=0.3)
        if legend_fontsize is not None:
            ax.legend(fontsize=legend_fontsize)
    fig.tight_layout()
    save_figure(fig, path, dpi=dpi)
