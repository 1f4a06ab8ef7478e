"""The one result type: a numpy structured array with ``time`` first, plus metadata.

fmpy's helpers (``fmpy.util.plot_result``, ``validate_result``, ``write_csv``)
accept such arrays directly, so continuous-time, sampled and co-simulation
results can be compared with the same tools.
"""

from __future__ import annotations

import csv

import numpy as np

__all__ = ["Result"]


_CSV_BLOCK = 65536          # rows formatted at a time by Result.to_csv

class Result:
    """Trajectories of one run.

    Parameters
    ----------
    data : numpy structured array
        One row per time point; the first field is ``time`` (s).
    meta : dict
        What produced it (mode, epsilon, solver, ...) and, under ``"error"``, the
        message of a run that stopped early (the data then hold what was computed).
    """

    def __init__(self, data, meta=None):
        if data.dtype.names is None or data.dtype.names[0] != "time":
            raise ValueError("Result data must be a structured array whose first field is 'time'")
        self.data = data
        self.meta = dict(meta or {})

    @classmethod
    def from_columns(cls, columns, meta=None):
        """Build from a dict of equal-length 1-D arrays; ``time`` must be one of them."""
        if "time" not in columns:
            raise ValueError("columns need a 'time' entry")
        names = ["time"] + [k for k in columns if k != "time"]
        length = len(columns["time"])
        dtype = [(k, np.asarray(columns[k]).dtype if np.asarray(columns[k]).dtype == bool else float)
                 for k in names]
        data = np.zeros(length, dtype=dtype)
        for k in names:
            data[k] = columns[k]
        return cls(data, meta)

    @property
    def names(self):
        return self.data.dtype.names

    @property
    def time(self):
        return self.data["time"]

    @property
    def failed(self):
        return "error" in self.meta

    def __getitem__(self, name):
        return self.data[name]

    def __len__(self):
        return len(self.data)

    def window(self, t0, t1):
        """Rows with t0 <= time <= t1."""
        mask = (self.time >= t0 - 1e-12) & (self.time <= t1 + 1e-12)
        return Result(self.data[mask], self.meta)

    def at(self, t, name):
        """Linear interpolation of one signal at time t."""
        return float(np.interp(t, self.time, self.data[name].astype(float)))

    def to_csv(self, path):
        """Write a CSV with a header row of field names (booleans as 0/1), atomically."""
        from ._files import atomic_path
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
            csv.writer(fh).writerow(self.names)
            # column by column, a block of rows at a time: the text csv.writer would write (a float
            # as its repr, a boolean as 0/1, rows ended by \r\n), in 0.6 of the time row by row takes
            block = _CSV_BLOCK
            for a in range(0, len(self.data), block):
                part = self.data[a:a + block]
                cols = [["1" if v else "0" for v in part[n].tolist()] if part[n].dtype == np.bool_
                        else list(map(repr, part[n].astype(float).tolist())) for n in self.names]
                fh.write("".join(",".join(row) + "\r\n" for row in zip(*cols)))

    def to_json_meta(self, path):
        """Write the metadata as strict JSON, atomically (see :func:`hgadapt._files.write_json`)."""
        from ._files import write_json
        write_json(path, self.meta)

    def plot(self, signals=None, path=None, t_range=None, title=None):
        """Plot signals against time, one axis per signal (or per group).

        Parameters
        ----------
        signals : list of str or list of tuple of str, optional
            A tuple puts several signals on one axis.  Default: every float field.
        path : str, optional
            Write a PNG there (headless backend).
        t_range : (float, float), optional
        title : str, optional

        Returns
        -------
        matplotlib.figure.Figure
        """
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        res = self if t_range is None else self.window(*t_range)
        if signals is None:
            signals = [k for k in self.names[1:] if self.data.dtype[k] != bool]
        groups = [s if isinstance(s, (tuple, list)) else (s,) for s in signals]
        fig, axes = plt.subplots(len(groups), 1, figsize=(7, 2.2 * len(groups)), sharex=True, squeeze=False)
        for ax, group in zip(axes[:, 0], groups):
            for name in group:
                ax.plot(res.time, res[name], label=name)
            ax.set_ylabel(", ".join(group))
            ax.grid(True, alpha=0.3)
            if len(group) > 1:
                ax.legend(loc="best")
        axes[-1, 0].set_xlabel("time (s)")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        if path is not None:
            from ._files import atomic_path
            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=110)
            plt.close(fig)
        return fig
