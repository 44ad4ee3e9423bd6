"""Pictures of rigid clusters (the paper's Fig. 1 look) and a networkx export."""

import numpy as np

from ._checks import array
from ._checks import edges as _edges


def draw_clusters(
    ax,
    positions,
    radii,
    pairs,
    node_cluster,
    rattler=None,
    box=None,
    branch=None,
    cmap="tab20",
    line_color="k",
    line_width=0.6,
):
    """Draw disks coloured by rigid cluster (one colour per cluster, floppy white, rattlers
    grey) and contacts as lines, half a branch vector from each of the two centres (a contact
    across the periodic boundary shows at both of its ends), clipped to the cell. Axes in the
    length unit of the positions (small-disk diameters for jamjax runs).

    positions (N, 2), radii (N,), pairs (M, 2), node_cluster (N,) int (-1: none), rattler (N,)
    bool or None, box (2, 2) or None (sets the limits), branch (M, 2) or None (straight lines).
    Returns ``ax``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    x = array("positions", positions, (None, 2))
    n = len(x)
    r = array("radii", radii, (n,))
    p = _edges(pairs, n)
    lab = array("node_cluster", node_cluster, (n,), np.int64)
    rat = np.zeros(n, bool) if rattler is None else array("rattler", rattler, (n,), bool)
    colours = plt.get_cmap(cmap)
    face = np.ones((n, 4))
    has = lab >= 0
    face[has] = colours(lab[has] % colours.N)
    face[rat] = (0.6, 0.6, 0.6, 1.0)
    disks = PatchCollection([Circle(xy, rr) for xy, rr in zip(x, r)], facecolors=face, edgecolors="0.3", linewidths=0.3)
    ax.add_collection(disks)
    b = x[p[:, 1]] - x[p[:, 0]] if branch is None else array("branch", branch, (len(p), 2))
    segs = np.concatenate(
        [np.stack([x[p[:, 0]], x[p[:, 0]] + 0.5 * b], axis=1), np.stack([x[p[:, 1]], x[p[:, 1]] - 0.5 * b], axis=1)]
    )
    lines = ax.add_collection(LineCollection(segs, colors=line_color, linewidths=line_width))
    from matplotlib.patches import Patch, Polygon

    sizes = np.bincount(lab[has]) if has.any() else np.zeros(0, int)
    handles = [
        Patch(facecolor=colours(c % colours.N), edgecolor="0.3", label=f"rigid cluster {c} ({sizes[c]} disks)")
        for c in np.argsort(-sizes)[:4]
        if sizes[c]
    ]
    if len(sizes) > 4:
        handles.append(Patch(facecolor="none", edgecolor="none", label=f"... {int((sizes > 0).sum())} clusters"))
    if np.any(~has & ~rat):  # only the kinds of disk the picture holds
        handles.append(Patch(facecolor="white", edgecolor="0.3", label="floppy"))
    if rat.any():
        handles.append(Patch(facecolor=(0.6, 0.6, 0.6), edgecolor="0.3", label=f"rattler ({int(rat.sum())})"))
    ax.legend(handles=handles, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, frameon=False)
    if box is not None:
        bx = np.asarray(box, dtype=float)
        corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]) @ bx.T
        ax.plot(corners[:, 0], corners[:, 1], color="0.5", lw=0.8)
        cell = Polygon(corners[:4], closed=True, facecolor="none", edgecolor="none")
        ax.add_patch(cell)
        lines.set_clip_path(cell)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set(xlabel="x (length unit: d, the small diameter)", ylabel="y (d)")
    return ax


def to_networkx(n_nodes, pairs, multiplicity=None, node_cluster=None, edge_cluster=None, redundant=None, rattler=None):
    """A ``networkx.MultiGraph`` with one edge per copy; node attributes ``cluster``, ``rattler``;
    edge attributes ``cluster`` and ``redundant`` (copies beyond the independent ones)."""
    import networkx as nx

    p = _edges(pairs, int(n_nodes))
    m = len(p)
    mult = np.ones(m, np.int64) if multiplicity is None else np.asarray(multiplicity, np.int64)
    g = nx.MultiGraph()
    for v in range(int(n_nodes)):
        attrs = {}
        if node_cluster is not None:
            attrs["cluster"] = int(node_cluster[v])
        if rattler is not None:
            attrs["rattler"] = bool(rattler[v])
        g.add_node(v, **attrs)
    for i, (u, v) in enumerate(p.tolist()):
        red = 0 if redundant is None else int(redundant[i])
        for c in range(int(mult[i])):
            attrs = {"redundant": c >= mult[i] - red}
            if edge_cluster is not None:
                attrs["cluster"] = int(edge_cluster[i])
            g.add_edge(u, v, **attrs)
    return g
