"""Does the decoder read the goal net's places, and how far are they from where the lead ends and starts?

For a checkpoint with a goal net (``fusion.goal``), per dataset: the median 2D error (px at 256) of its two
places (goal = where the lead ends, start = where it starts; ``TraceGen.keypoint_places(batch, "lead")``),
then the trace errors (moving ADE / FDE, lead FDE) of samples drawn with three sets of places given to the
decoder: the net's (what prediction does), the training trace's own (an oracle: how good the traces get with
a perfect goal net) and the trace's places of another sample of the batch (swapped: if this changes nothing,
the decoder ignores the places) — and, with an end-effector head (``fusion.ee_track``), the errors of its
track against the logged one (per task also its reach: how far along the logged 2D step its last step goes,
and along the step between the net's places it was given; and of the via place, ``fusion.ee_via``; with
heights, ``fusion.ee_height``, how far its lowest point lies above the logged one's, per task). Then the
rigid reference — every true lead point moved by the true step from the start place to the goal place (how
far a perfect gate and goal get with a rigid move) — and, with a lead prior (``fusion.goal_prior``), the
mean gate on the lead points, on the other moving points and on the static ones.

    .venv/bin/python benchmarks/goal_diagnostics.py --checkpoint RUN/final --data DATA/train DATA/heldout
"""

from __future__ import annotations

import argparse
from pathlib import Path

REFERENCE_PX = 256.0
METRICS = ("ade_px_moving", "fde_px_moving", "fde_px_lead")


def lift(uvz, K, image_wh):
    """(B, M, 3) u/W, v/H, z -> (B, M, 3) camera points (metres)."""
    import torch

    pixels = uvz[..., :2].double() * image_wh.double()[:, None]
    rays = torch.linalg.solve(
        K.double()[:, None], torch.cat([pixels, torch.ones_like(pixels[..., :1])], -1)[..., None]
    )
    return rays[..., 0] * uvz[..., 2:3].double()


def track_errors_3d(track, batch):
    """Per sample with a track, depth and K: 3D errors (cm) of the predicted end-effector track's start and
    end (last valid step), and of its end placed as the logged start plus the predicted displacement (what
    a controller that starts from the robot's own pose reaches)."""
    import torch

    has = batch["has_ee"].bool() & batch["has_depth"].bool() & batch["has_K"].bool()
    K, wh = batch["K"], batch["image_wh"]
    pred, truth = lift(track.float().cpu(), K, wh), lift(batch["ee_uvz"].float(), K, wh)
    rows = torch.arange(len(has))
    last = batch["valid"].long().cumsum(1).argmax(1)
    start = torch.linalg.vector_norm(pred[:, 0] - truth[:, 0], dim=-1)
    end = torch.linalg.vector_norm(pred[rows, last] - truth[rows, last], dim=-1)
    moved = truth[:, 0] + pred[rows, last] - pred[:, 0]
    moved_err = torch.linalg.vector_norm(moved - truth[rows, last], dim=-1)
    return start[has] * 100.0, end[has] * 100.0, moved_err[has] * 100.0


def track_reach(track, batch, places):
    """Per sample: (the predicted track's last-step 2D displacement projected on the logged one, over the
    logged one's squared length — 1 = it goes as far as the logged end-effector, < 1 it stops short) and
    (the same against the step between the ``places`` (B, 2, 2) the head was given: the head's own
    shortfall)."""
    import torch

    truth = batch["ee_uvz"].float()
    last = batch["valid"].long().cumsum(1).argmax(1)
    rows = torch.arange(len(truth))
    logged = truth[rows, last, :2] - truth[:, 0, :2]
    moved = track[:, -1, :2].float().cpu() - track[:, 0, :2].float().cpu()
    given = (places[:, 0] - places[:, 1]).float().cpu()
    reach = (moved * logged).sum(-1) / (logged * logged).sum(-1).clamp_min(1e-12)
    own = (moved * given).sum(-1) / (given * given).sum(-1).clamp_min(1e-12)
    return reach, own


def task_rows(batch) -> dict[str, list[int]]:
    """Sample indices per task (the episode id's task name, e.g. ``block`` of ``sim.block_000003``)."""
    import re

    rows: dict[str, list[int]] = {}
    for i, episode in enumerate(batch["episode_id"]):
        rows.setdefault(re.split(r"[._]", episode)[-2], []).append(i)
    return rows


def _select(batch, rows):
    """The batch's samples at ``rows`` (tensors indexed, lists picked)."""
    import torch

    index = torch.tensor(rows)
    return {
        k: v[index] if isinstance(v, torch.Tensor) else [v[i] for i in rows] if isinstance(v, list) else v
        for k, v in batch.items()
    }


def oracle_ee_track(model, batch, located, truth, has):
    """(B, L+1, 3) the end-effector head's track when the goal net's places are the logged ones (goal,
    start and, with a via map and a table, the via place); the net's own where a sample has none."""
    import torch

    from tracegen.model.goal import Places

    positions = located.places.positions.clone()
    positions[:, :2] = torch.where(has[:, None, None], truth, positions[:, :2])
    if positions.shape[1] > 2 and located.table is not None:
        via, has_via = model.via_places(batch, located.table)
        positions[:, 2] = torch.where(has_via[:, None], via, positions[:, 2])
    fixed = Places(positions, located.places.logits, located.places.depth_maps)
    forward = model.goal_net.forward
    model.goal_net.forward = lambda pixels, instruction: fixed
    try:
        return model.locate(batch).ee_track
    finally:
        model.goal_net.forward = forward


def _logged_heights(model, located, batch):
    """(B, L+1) the logged track's heights over the fitted table (m), and (B,) which samples have them."""
    from tracegen.model.table_plane import point_height

    K, wh = model._intrinsics(batch)
    truth = batch["ee_uvz"].float()
    heights = point_height(located.table, truth[..., :2], truth[..., 2], K, wh)
    return heights, batch["has_ee"].bool() & located.table.ok


def _task_of(episode: str) -> str:
    import re

    return re.split(r"[._]", episode)[-2]


def lowest_height_errors(model, located, batch) -> str:
    """Per task (the episode id's task name): how far (cm) the predicted track's lowest height over the
    table lies above the logged track's lowest (median, min..max over samples with a track and a table)."""
    import torch

    true_heights, ok = _logged_heights(model, located, batch)
    valid = batch["valid"].bool()
    true_low = torch.where(valid, true_heights, torch.full_like(true_heights, float("inf"))).amin(1)
    diff = (located.ee_heights.float().amin(1) - true_low) * 100.0
    by_task: dict[str, list[float]] = {}
    for i, episode in enumerate(batch["episode_id"]):
        if bool(ok[i]):
            by_task.setdefault(_task_of(episode), []).append(float(diff[i]))
    parts = []
    for task, values in sorted(by_task.items()):
        v = torch.tensor(values)
        parts.append(f"{task} {v.median():+.1f} ({v.min():+.1f}..{v.max():+.1f})")
    return ", ".join(parts)


def arch_heights(model, located, batch) -> str:
    """Per task: the medians (cm over the table, logged / predicted, within each sample's valid steps) of
    the track's highest point and of its lowest point after that peak (where a fold lays the edge down)."""
    import numpy as np

    true_heights, ok = _logged_heights(model, located, batch)
    valid = batch["valid"].bool().numpy()
    rows: dict[str, list[list[float]]] = {}
    for i, episode in enumerate(batch["episode_id"]):
        if not bool(ok[i]):
            continue
        cells = []
        for h in (true_heights[i].numpy(), located.ee_heights[i].float().detach().numpy()):
            h = 100.0 * h[valid[i]]
            peak = int(np.argmax(h))
            cells += [float(h[peak]), float(h[peak:].min())]
        rows.setdefault(_task_of(episode), []).append(cells)
    parts = []
    for task, values in sorted(rows.items()):
        tp, tl, pp, pl = np.median(np.asarray(values), axis=0)
        parts.append(f"{task} peak {tp:.1f} / {pp:.1f}, low after it {tl:.1f} / {pl:.1f}")
    return ", ".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--checkpoint", type=Path, required=True, help="a trained model with a goal net")
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="forged datasets")
    parser.add_argument("--samples", type=int, default=30, help="samples per dataset evaluated")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument(
        "--places-only",
        action="store_true",
        help="stop after the places and the end-effector track (skip sampling the decoder three times)",
    )
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from tracegen.bench.metrics import TraceErrorAccumulator
    from tracegen.model import TraceGen
    from tracegen.model.goal import Places
    from tracegen.trace import TraceSpec
    from tracegen.train.config import DataConfig
    from tracegen.train.datasets import collate, open_datasets

    model = TraceGen.from_pretrained(args.checkpoint).eval()
    if model.goal_net is None:
        raise SystemExit(f"goal_diagnostics: {args.checkpoint} has no goal net (fusion.goal)")
    net_forward = model.goal_net.forward
    for path in args.data:
        data = DataConfig(paths=(str(path),), val_fraction=0.0, image_size=args.image_size)
        dataset = open_datasets(data, TraceSpec()).train
        batch = collate([dataset[i] for i in range(min(args.samples, len(dataset)))])
        located = model.locate(batch)
        net_places = located.places.positions[:, :2].detach()
        truth, has = model.keypoint_places(batch, "lead")
        err_all = torch.linalg.vector_norm(located.places.positions[:, :2] - truth, dim=-1) * REFERENCE_PX
        err = err_all[has]
        via_all, has_via_all = None, None
        print(
            f"{path.name}: {int(has.sum())} samples; goal {err[:, 0].median():.1f} px, "
            f"start {err[:, 1].median():.1f} px (median)",
            flush=True,
        )
        if located.places.positions.shape[1] > 2 and located.table is not None and "has_ee" in batch:
            via, has_via = model.via_places(batch, located.table)
            via_all = torch.linalg.vector_norm(located.places.positions[:, 2] - via, dim=-1) * REFERENCE_PX
            has_via_all = has_via
            if bool(has_via.any()):
                print(f"  via place: {via_all[has_via].median():.1f} px (median)", flush=True)
        if located.ee_track is not None and "has_ee" in batch:
            from tracegen.bench.heldout import _ee_errors

            total, count = _ee_errors(located.ee_track, batch, torch.zeros(3, dtype=torch.float64), 0)
            if count:
                ade, fde, dz = (total / count).tolist()
                print(
                    f"  end-effector track: ADE {ade:.1f} px, FDE {fde:.1f} px, depth at the end {dz:.1f} cm"
                )
            if located.ee_heights is not None and located.table is not None:
                print(
                    f"  lowest height, predicted - logged (cm): {lowest_height_errors(model, located, batch)}"
                )
                print(f"  heights, logged / predicted (cm, median): {arch_heights(model, located, batch)}")
            start_cm, end_cm, moved_cm = track_errors_3d(located.ee_track, batch)
            if len(start_cm):
                print(
                    f"  end-effector track in 3D (cm, median): start {start_cm.median():.1f}, end "
                    f"{end_cm.median():.1f}; end as the true start + the predicted displacement "
                    f"{moved_cm.median():.1f}",
                    flush=True,
                )
            oracle = oracle_ee_track(model, batch, located, truth, has)
            total, count = _ee_errors(oracle, batch, torch.zeros(3, dtype=torch.float64), 0)
            if count:
                ade, fde, dz = (total / count).tolist()
                _, end_cm, _ = track_errors_3d(oracle, batch)
                print(
                    f"  end-effector track with the true places (the head's own error): ADE {ade:.1f} px, "
                    f"FDE {fde:.1f} px, depth at the end {dz:.1f} cm; end in 3D {end_cm.median():.1f} cm"
                )
            for task, rows in task_rows(batch).items():
                cells = []
                for name, track in (("net places", located.ee_track), ("true places", oracle)):
                    zero = torch.zeros(3, dtype=torch.float64)
                    total, count = _ee_errors(track[rows], _select(batch, rows), zero, 0)
                    if count:
                        ade, fde, _ = (total / count).tolist()
                        cells.append(f"{name} ADE {ade:.1f} / FDE {fde:.1f} px")
                index = torch.tensor(rows)
                goal_px = err_all[index, 0][has[index]]
                cells.append(
                    f"goal place median / mean {goal_px.median():.1f} / {goal_px.mean():.1f} px, "
                    f"start {err_all[index, 1][has[index]].median():.1f}"
                )
                if via_all is not None:
                    via_px = via_all[index][has_via_all[index]]
                    cells.append(f"via place {via_px.median():.1f} / {via_px.mean():.1f} px")
                reach, own = track_reach(located.ee_track[index], _select(batch, rows), net_places[index])
                cells.append(
                    f"reach {reach.median():.2f} of the logged step, {own.median():.2f} of the net's"
                )
                print(f"    {task} ({len(rows)}): end-effector track, " + "; ".join(cells))
        if args.places_only:
            continue
        given = {"net": None, "oracle": truth, "swapped": truth.roll(1, dims=0)}
        for name, places in given.items():
            if places is not None:
                # the given goal and start; the net's own via place, if it has one
                given_positions = torch.cat([places, located.places.positions[:, 2:]], dim=1)
                fixed = Places(given_positions, located.places.logits, located.places.depth_maps)
                model.goal_net.forward = lambda pixels, instruction, fixed=fixed: fixed
            try:
                with torch.no_grad():
                    pred = model.sample(batch, steps=args.steps, solver="heun", seed=0)
            finally:
                model.goal_net.forward = net_forward
            acc = TraceErrorAccumulator(moving_threshold_px=5.0)
            keys = ("uvz", "valid", "visible", "has_depth", "K", "has_K", "image_wh")
            acc.update(pred.float(), *(batch[k] for k in keys))
            out = acc.compute()
            print(f"  places {name:8s} " + "  ".join(f"{k} {out[k]:.2f}" for k in METRICS), flush=True)
        lead = model.lead_points(batch)
        ends, moving = model.trace_ends(batch)
        start_uv = batch["uvz"][:, :, 0, :2].float()
        rigid = start_uv + (truth[:, 0] - truth[:, 1])[:, None]
        rigid_err = torch.linalg.vector_norm(rigid - ends, dim=-1)[lead] * REFERENCE_PX
        print(f"  rigid move of the true lead by the true step: {rigid_err.mean():.2f} px (mean)", flush=True)
        if model.lead_prior is not None:
            with torch.no_grad():
                gate = torch.sigmoid(model.lead_prior.gate(model.conditions(batch).local.float()))[..., 0]
            print(
                f"  lead prior gate: lead {gate[lead].mean():.2f}, other moving "
                f"{gate[moving & ~lead].mean():.2f}, static {gate[~moving].mean():.2f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
