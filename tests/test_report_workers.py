"""lavctl.report.workers: the report's figures drawn in a forked worker are the figures drawn in-process."""

from __future__ import annotations


def test_figures_drawn_in_the_worker_are_the_figures_drawn_here(tmp_path):
    # The report draws its figures in a forked worker while it computes the next ones. The PNG the page
    # embeds must be the file's, and the same bytes as the figure drawn in the report's own process; a
    # figure that does not pickle (a formatter holding a lambda) is drawn here instead.
    import base64

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    from lavctl.report.workers import FORKED, Writer, worker_pool

    def figure(unpicklable=False):
        fig, ax = plt.subplots(figsize=(3, 2), layout="constrained")
        ax.plot([0, 1, 2], [0, 1, 4], label="y")
        ax.legend()
        if unpicklable:
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.1f} s"))
        return fig

    pool = worker_pool(workers=1)
    assert pool is not None  # this machine has two cores
    try:
        pooled, local = Writer(tmp_path / "pooled", pool), Writer(tmp_path / "local")
        entries = [pooled.figure(figure(), "plain"), pooled.figure(figure(True), "lambda")]
        assert entries[0]["data"] == ""  # drawn in the worker, filled in by finish()
        assert entries[1]["data"] != ""  # could not be pickled: drawn here at once
        pooled.finish()
        local_entries = [local.figure(figure(), "plain"), local.figure(figure(True), "lambda")]
    finally:
        pool.shutdown()
        FORKED.clear()
    for entry, mine in zip(entries, local_entries):
        png = (tmp_path / "pooled" / "figures" / f"{entry['name']}.png").read_bytes()
        assert base64.b64decode(entry["data"]) == png == base64.b64decode(mine["data"])
        assert (tmp_path / "pooled" / "figures" / f"{entry['name']}.svg").stat().st_size > 1000
