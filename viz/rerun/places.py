"""The diktiometric map and the negotiation as rerun columns (``map/...``, ``negotiation/...``).

Rows are what ``Sink.map`` and ``Sink.negotiation`` were handed, one per cycle; each row is
the whole map (or the whole round), so latest-at shows it complete at any cycle. Everything is
in the world frame (the ``map`` and ``negotiation`` roots carry the y-up mirror).

A place's view is in its own frame: its corners, chains and extent are placed by
``T_world_place``, all places of a row in one vectorised pass. Views are kept by the map
(frozen ``LocalView`` objects, replaced when a place merges a new view), so their arrays are
cached by identity across rows (``ViewArrayCache``): a map of 50 places is not re-read
corner by corner every cycle.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from diktiometric.lasmap.views import LocalView
from diktiometric.sink import ArcDrawing, PlaceDrawing, ProposalDrawing
from viz.drawables import (
    ViewArrays,
    bowed_arc_xy,
    frame_axes_xy,
    local_view_arrays,
    place_extent_place_xy,
    stack_xy,
)
from viz.rerun.columns import (
    Rows,
    points_columns,
    posed_rows_xy,
    rows_time_columns,
    strip_list_columns,
    strips_columns,
)
from viz.style import (
    ARC_COLOURS,
    CHOSEN_COLOUR,
    COUNTER_COLOUR,
    CURRENT_PLACE_COLOUR,
    PLACE_AXIS_COLOURS,
    PLANNED_PATH_COLOUR,
    REJECTED_COLOUR,
    VETO_COLOUR,
    proposer_colour,
    rgb,
)

PLACE_AXIS_M = 0.5  # length of a place frame's axes in the map view
GRAPH_UNITS_PER_M = 60.0  # place origins in the map graph view


class ViewArrayCache:
    """``local_view_arrays`` of each place's view, kept while the view is in the map (the view
    object is held with its arrays, so its ``id`` cannot be reused meanwhile)."""

    def __init__(self) -> None:
        self._by_id: dict[int, tuple[LocalView, ViewArrays, np.ndarray]] = {}

    def get(self, view: LocalView) -> tuple[ViewArrays, np.ndarray]:
        """The view's arrays and its extent outline (5, 2), both in the place frame."""
        hit = self._by_id.get(id(view))
        if hit is None or hit[0] is not view:
            hit = (view, local_view_arrays([view]), place_extent_place_xy(view))
            self._by_id[id(view)] = hit
        return hit[1], hit[2]

    def keep_only(self, views: Sequence[LocalView]) -> None:
        """Forget every view but these (the latest map's)."""
        alive = {id(v) for v in views}
        self._by_id = {k: v for k, v in self._by_id.items() if k in alive}


def map_key(places: Sequence[PlaceDrawing], arcs: Sequence[ArcDrawing], current: int | None):
    """What makes two maps draw the same: the places' ids, views and frames, the arcs, the
    current place (a cycle with an unchanged map sends no row)."""
    return (
        tuple((p.place_id, id(p.view), np.asarray(p.T_world_place).tobytes()) for p in places),
        tuple(arcs),
        current,
    )


def send_map(rec: rr.RecordingStream, rows: Rows, cache: ViewArrayCache) -> None:
    """The batch's maps: place frames, labels, extents, extended views, corners by kind, arcs by
    kind (loops bowed, rejected ones grey), the current place highlighted; the graph."""
    indexes = rows_time_columns(rows)
    frames_origin, frames_vec, frame_counts = [], [], []
    label_xy, labels, label_counts = [], [], []
    corners_xy, corner_ids, corner_counts = [], [], []
    edges_xy, edge_lengths, edge_counts = [], [], []
    extents, extent_counts, current, current_counts = [], [], [], []
    arcs_strips, arcs_colours, arcs_counts = [], [], []
    node_ids, node_xy, node_counts, edge_pairs, pair_counts = [], [], [], [], []
    for places, arcs, current_id in rows.data:
        parts = [cache.get(p.view) for p in places]
        poses = np.array([np.asarray(p.T_world_place, float)[:3] for p in places]).reshape(-1, 3)
        # the frames' axes: x then y of each place, from its origin
        axes = np.array([frame_axes_xy(T, PLACE_AXIS_M) for T in poses]).reshape(-1, 2, 2)
        frames_origin.append(axes[:, 0])
        frames_vec.append(axes[:, 1] - axes[:, 0])
        frame_counts.append(len(axes))
        label_xy.append(poses[:, :2])
        labels += [f"P{p.place_id} ({p.n_views})" for p in places]
        label_counts.append(len(places))
        n_c = [len(a.corners_xy) for a, _ in parts]
        corners_xy.append(posed_rows_xy(poses, stack_xy([a.corners_xy for a, _ in parts]), n_c))
        corner_ids += [a.class_ids for a, _ in parts]
        corner_counts.append(sum(n_c))
        n_v = [len(a.edge_vertices_xy) for a, _ in parts]
        edges_xy.append(posed_rows_xy(poses, stack_xy([a.edge_vertices_xy for a, _ in parts]), n_v))
        edge_lengths += [a.edge_lengths for a, _ in parts]
        edge_counts.append(sum(len(a.edge_lengths) for a, _ in parts))
        n_e = [len(e) for _, e in parts]
        placed = posed_rows_xy(poses, stack_xy([e for _, e in parts]), n_e)
        outlines = np.split(placed, np.cumsum(n_e)[:-1]) if places else []
        pairs = [(p, o) for p, o in zip(places, outlines, strict=True) if len(o)]
        extents += [o for _, o in pairs]
        extent_counts.append(len(pairs))
        mine = [o for p, o in pairs if p.place_id == current_id]
        current += mine
        current_counts.append(len(mine))
        origin = {p.place_id: T[:2] for p, T in zip(places, poses, strict=True)}
        drawn = [a for a in arcs if a.source_id in origin and a.target_id in origin]
        for a in drawn:
            ab = origin[a.source_id], origin[a.target_id]
            arcs_strips.append(bowed_arc_xy(*ab) if a.kind == "loop" else np.array(ab))
            arcs_colours.append(
                rgb(ARC_COLOURS.get(a.kind, "#777777") if a.accepted else REJECTED_COLOUR)
            )
        arcs_counts.append(len(drawn))
        node_ids += [f"P{p.place_id}" for p in places]
        # the graph view draws y down, in its own units (a node's box is ~40 of them wide)
        node_xy.append(poses[:, :2] * [GRAPH_UNITS_PER_M, -GRAPH_UNITS_PER_M])
        node_counts.append(len(places))
        edge_pairs += [(f"P{a.source_id}", f"P{a.target_id}") for a in drawn]
        pair_counts.append(len(drawn))
    cache.keep_only([p.view for p in rows.data[-1][0]])
    send = rec.send_columns
    axis_colours = np.array([rgb(c) for c in PLACE_AXIS_COLOURS], dtype=np.uint8)
    n_axes = sum(frame_counts)
    send(
        "map/places/frames",
        indexes=indexes,
        columns=rr.Arrows2D.columns(
            origins=stack_xy(frames_origin).astype(np.float32),
            vectors=stack_xy(frames_vec).astype(np.float32),
            colors=np.tile(axis_colours, (n_axes // 2, 1)),
        ).partition(frame_counts),
    )
    send(
        "map/places/labels",
        indexes=indexes,
        columns=points_columns(stack_xy(label_xy), label_counts, labels=labels),
    )
    ids = np.concatenate(corner_ids) if corner_ids else np.zeros(0, np.uint16)
    send(
        "map/places/corners",
        indexes=indexes,
        columns=points_columns(stack_xy(corners_xy), corner_counts, ids),
    )
    lengths = np.concatenate(edge_lengths) if edge_lengths else np.zeros(0, np.int32)
    send(
        "map/places/views",
        indexes=indexes,
        columns=strips_columns(stack_xy(edges_xy), lengths, edge_counts),
    )
    send(
        "map/places/extents",
        indexes=indexes,
        columns=strip_list_columns(extents, extent_counts),
    )
    send("map/current", indexes=indexes, columns=strip_list_columns(current, current_counts))
    send(
        "map/arcs",
        indexes=indexes,
        columns=strip_list_columns(
            arcs_strips, arcs_counts, colors=np.array(arcs_colours, np.uint8).reshape(-1, 3)
        ),
    )
    send(
        "map/graph",
        indexes=indexes,
        columns=rr.GraphNodes.columns(
            node_ids=node_ids, positions=stack_xy(node_xy).astype(np.float32), labels=node_ids
        ).partition(node_counts),
    )
    send(
        "map/graph",
        indexes=indexes,
        columns=rr.GraphEdges.columns(edges=edge_pairs).partition(pair_counts),
    )


def proposal_label(p: ProposalDrawing) -> str:
    """``#id PROPOSER c=0.70`` (or ``vetoed``), ``counter to #k`` for a counter-proposal."""
    state = "vetoed" if p.vetoes else f"c={p.consensus:.2f}"
    counter = f", counter to #{p.counter_to}" if p.counter_to is not None else ""
    return f"#{p.proposal_id} {p.proposer} {state}{counter}"


def send_negotiation(rec: rr.RecordingStream, rows: Rows) -> None:
    """The batch's negotiation rounds: every proposal at its target (colour of its proposer,
    labelled), the vetoes with their reasons, an arrow from each vetoed proposal to its
    counter, the chosen target and PP's planned path."""
    indexes = rows_time_columns(rows)
    props_xy, props_colours, props_labels, props_counts = [], [], [], []
    veto_xy, veto_labels, veto_counts = [], [], []
    counter_from, counter_to, counter_counts = [], [], []
    chosen_xy, chosen_labels, chosen_counts = [], [], []
    paths, path_counts = [], []
    for round_id, proposals, chosen_id, path_xy in rows.data:
        target = {p.proposal_id: np.asarray(p.target_world_xy, float)[:2] for p in proposals}
        names = list(dict.fromkeys(p.proposer for p in proposals))
        for p in proposals:
            props_xy.append(target[p.proposal_id])
            props_colours.append(rgb(proposer_colour(p.proposer, names.index(p.proposer))))
            props_labels.append(proposal_label(p))
        props_counts.append(len(proposals))
        vetoed = [p for p in proposals if p.vetoes]
        for p in vetoed:
            veto_xy.append(target[p.proposal_id])
            veto_labels.append("; ".join(f"veto {agent}: {reason}" for agent, reason in p.vetoes))
        veto_counts.append(len(vetoed))
        counters = [p for p in proposals if p.counter_to in target]
        for p in counters:
            counter_from.append(target[p.counter_to])
            counter_to.append(target[p.proposal_id])
        counter_counts.append(len(counters))
        chosen = [p for p in proposals if p.proposal_id == chosen_id]
        for p in chosen:
            chosen_xy.append(target[p.proposal_id])
            chosen_labels.append(f"round {round_id}: chosen #{p.proposal_id} ({p.proposer})")
        chosen_counts.append(len(chosen))
        path = np.asarray(path_xy, dtype=float).reshape(-1, 2)
        paths += [path] if len(path) >= 2 else []
        path_counts.append(1 if len(path) >= 2 else 0)
    send = rec.send_columns
    send(
        "negotiation/proposals",
        indexes=indexes,
        columns=points_columns(
            stack_xy(props_xy),
            props_counts,
            colors=np.array(props_colours, np.uint8).reshape(-1, 3),
            labels=props_labels,
        ),
    )
    send(
        "negotiation/vetoes",
        indexes=indexes,
        columns=points_columns(stack_xy(veto_xy), veto_counts, labels=veto_labels),
    )
    start, end = stack_xy(counter_from), stack_xy(counter_to)
    send(
        "negotiation/counters",
        indexes=indexes,
        columns=rr.Arrows2D.columns(
            origins=start.astype(np.float32), vectors=(end - start).astype(np.float32)
        ).partition(counter_counts),
    )
    send(
        "negotiation/chosen",
        indexes=indexes,
        columns=points_columns(stack_xy(chosen_xy), chosen_counts, labels=chosen_labels),
    )
    send("negotiation/path", indexes=indexes, columns=strip_list_columns(paths, path_counts))


# the look of the map and negotiation entities, logged once (static) by the sink
def looks() -> dict[str, object]:
    return {
        "map/places/labels": rr.Points2D.from_fields(
            colors=[(0, 0, 0)], radii=[0.06], show_labels=True
        ),
        "map/places/corners": rr.Points2D.from_fields(radii=[0.07], show_labels=False),
        "map/places/views": rr.LineStrips2D.from_fields(colors=[(68, 68, 68)], radii=[0.025]),
        "map/places/extents": rr.LineStrips2D.from_fields(colors=[(127, 127, 127)], radii=[0.008]),
        "map/places/frames": rr.Arrows2D.from_fields(radii=[0.02]),
        "map/current": rr.LineStrips2D.from_fields(
            colors=[rgb(CURRENT_PLACE_COLOUR)], radii=[0.04]
        ),
        "map/arcs": rr.LineStrips2D.from_fields(radii=[0.03]),
        "negotiation/proposals": rr.Points2D.from_fields(radii=[0.15], show_labels=True),
        # the veto and chosen disks under the proposal dots (points draw at 30 by default)
        "negotiation/vetoes": rr.Points2D.from_fields(
            colors=[rgb(VETO_COLOUR)], radii=[0.25], show_labels=True, draw_order=25.0
        ),
        "negotiation/counters": rr.Arrows2D.from_fields(colors=[rgb(COUNTER_COLOUR)], radii=[0.03]),
        "negotiation/chosen": rr.Points2D.from_fields(
            colors=[rgb(CHOSEN_COLOUR)], radii=[0.3], show_labels=True, draw_order=24.0
        ),
        "negotiation/path": rr.LineStrips2D.from_fields(
            colors=[rgb(PLANNED_PATH_COLOUR)], radii=[0.04]
        ),
    }


__all__ = [
    "PLACE_AXIS_M",
    "ViewArrayCache",
    "looks",
    "map_key",
    "proposal_label",
    "send_map",
    "send_negotiation",
]
