"""The metrics of a task's rows of one back-end with their reductions run once over the rows
stacked (:func:`scores`): rows of one layout (the same planes touched in the same order, known
normals, the same numbers of configurations) as (rows, ...) arrays.  Every reduction runs along a
row's own axis and every product is a stacked matrix product, so each row's numbers are the bits
:mod:`.metrics` gives it alone (a test holds the two to it)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from planecal.experiments import metrics
from planecal.experiments.alignment import identifiable_basis, scale_observable
from planecal.models.tips import Tips


def layout(prepared) -> tuple | None:
    """What rows must share to be scored stacked, or None where a plane's normal is fitted per
    row (such a row is scored alone)."""
    ds, full = prepared.dataset, prepared.problem_all
    normals = []
    for label in dict.fromkeys(ds.touches.labels.tolist()):
        normal = ds.planes.planes[label].normal
        if normal is None:
            return None
        normals.append((label, tuple(np.asarray(normal, dtype=float).tolist())))
    return (
        ds.touches.labels.tobytes(),
        ds.test_touches.labels.tobytes(),
        ds.touches.labels.dtype.str,
        ds.test_touches.labels.dtype.str,
        tuple(normals),
        ds.test_q.shape,
        ds.align_q.shape,
        tuple(full.robot.parameter_names),
        identifiable_basis(full)[0].shape,
        scale_observable(full),
    )


def scores(
    batch: Sequence, results: Sequence, memos: Sequence[Tips], aligned: Sequence[np.ndarray]
) -> list[dict]:
    """The metrics of rows of one :func:`layout` (``batch``: their trials' prepared data sets,
    ``memos``: their :class:`.tips.Tips` holding every pass, ``aligned``: their aligned tips)."""
    ds0 = batch[0].dataset
    est = [r.robot for r in results]
    actual, nominal = [p.dataset.actual for p in batch], [p.dataset.nominal for p in batch]

    def stack(robots, sets):
        return np.stack([memo(robot, q) for memo, robot, q in zip(memos, robots, sets)])

    touches, test_touches = (
        [p.dataset.touches.q for p in batch],
        [p.dataset.test_touches.q for p in batch],
    )
    test_q, align_q = [p.dataset.test_q for p in batch], [p.dataset.align_q for p in batch]
    est_touch, nom_touch, act_touch = (
        stack(est, touches),
        stack(nominal, touches),
        stack(actual, touches),
    )
    est_test, nom_test = stack(est, test_touches), stack(nominal, test_touches)
    est_q, act_q = stack(est, test_q), stack(actual, test_q)
    shift = np.mean(stack(actual, align_q) - stack(est, align_q), axis=1)

    labels = list(dict.fromkeys(ds0.touches.labels.tolist()))
    normal = {label: np.asarray(ds0.planes.planes[label].normal, dtype=float) for label in labels}
    offset = {
        label: (
            np.ascontiguousarray(est_touch[:, ds0.touches.labels == label]) @ normal[label]
        ).mean(axis=1)
        for label in labels
    }

    def deviations(tips, touches):
        out = np.empty(tips.shape[:2])
        for label, rows in memos[0].touch_rows(touches).items():
            out[:, rows] = tips[:, rows] @ normal[label] - offset[label][:, None]
        return out

    cal_before, cal_after = deviations(nom_touch, ds0.touches), deviations(est_touch, ds0.touches)
    test_before, test_after = (
        deviations(nom_test, ds0.test_touches),
        deviations(est_test, ds0.test_touches),
    )
    found = [{} for _ in batch]  # the columns in the order of trials._scores
    _parameter_errors(found, batch, est, actual, _scale_error(est_touch, act_touch))
    _put(found, "position_rms", _rms(np.stack(aligned) - act_q))
    _put(found, "position_rms_raw", _rms(est_q - act_q))
    _put(found, "position_rms_translation_removed", _rms(est_q - act_q + shift[:, None]))
    _put(found, "scale_error", _scale_error(est_q, act_q))
    _put(found, "length_ratio", [p.problem.length_ratio(r.x) for p, r in zip(batch, results)])
    _put(found, "cal_rms_before", _rms(cal_before))
    _put(found, "cal_rms_after", _rms(cal_after))
    for stage, deviation in (
        ("before", test_before),
        ("after", test_after),
    ):  # NaN without test touches
        held = len(ds0.test_touches) > 0
        _put(
            found, f"heldout_rms_{stage}", _rms(deviation) if held else np.full(len(batch), np.nan)
        )
        _put(
            found,
            f"heldout_max_{stage}",
            np.abs(deviation).max(axis=1) if held else np.full(len(batch), np.nan),
        )
    _table3(found, ds0.test_touches, normal, memos[0], test_before, test_after)
    for row, p, r in zip(found, batch, results):
        row["identified"] = json.dumps(
            {k: float(v) for k, v in p.problem.parameter_errors(r.x).items()}
        )
    return found


def _put(found: list[dict], key: str, values) -> None:
    for row, value in zip(found, values):
        row[key] = float(value)


def _rms(values: np.ndarray) -> np.ndarray:
    """:func:`.metrics.rms` of each row of ``values`` (rows, m) or (rows, m, 3)."""
    return np.sqrt(np.mean(values**2 if values.ndim == 2 else np.sum(values**2, axis=-1), axis=-1))


def _scale_error(est: np.ndarray, act: np.ndarray) -> np.ndarray:
    """:func:`.metrics.length_scale_error` of each row's tips (rows, m, 3)."""
    d_est, d_act = (np.linalg.norm(np.diff(tips, axis=1), axis=2) for tips in (est, act))
    return (d_est[:, None, :] @ d_act[:, :, None])[:, 0, 0] / (
        d_act[:, None, :] @ d_act[:, :, None]
    )[:, 0, 0] - 1.0


def _table3(
    found: list[dict], test_touches, normal: dict, memo: Tips, before: np.ndarray, after: np.ndarray
) -> None:
    """:func:`.metrics.table3_statistics` of each row (deviations (rows, m) of the test touches)."""
    nan = np.full(len(found), np.nan)
    axis = np.empty(len(test_touches), dtype=int)
    for label, rows in memo.touch_rows(test_touches).items():
        k = metrics.axis_of(normal[label])
        axis[rows] = -1 if k is None else k
    for stage, deviation in zip(metrics.TABLE3_STAGES, (before, after)):
        deviation, columns = np.abs(deviation), {}
        for k, a in enumerate(metrics.AXES):
            values = np.ascontiguousarray(deviation[:, axis == k])  # each row's reduction as alone
            n = values.shape[1]
            if not n:  # no test touch on a plane perpendicular to this axis
                columns.update({f"{stat}_d{a}": nan for stat in metrics.TABLE3_STATS})
                continue
            columns[f"avg_d{a}"] = values.mean(axis=1)
            columns[f"stdev_d{a}"] = values.std(axis=1, ddof=1) if n > 1 else np.zeros(len(found))
            columns[f"max_d{a}"] = values.max(axis=1)
        for stat in metrics.TABLE3_STATS:
            for a in metrics.AXES:
                _put(found, f"{stage}_{stat}_d{a}", columns[f"{stat}_d{a}"])


def _parameter_errors(found: list[dict], batch, est, actual, scale_error: np.ndarray) -> None:
    """:func:`.metrics.identifiable_parameter_error` of each row (``scale_error``: each row's
    length scale error on its touches, used where the scale is unobservable)."""
    full = [p.problem_all for p in batch]
    V = np.stack([identifiable_basis(f)[0] for f in full])
    P = V @ V.transpose(0, 2, 1)
    param_scale = np.stack([f.param_scale for f in full])
    p = np.stack([r.parameters for r in est])
    truth = np.stack([r.parameters for r in actual])
    lengths = full[0].robot.is_length
    if not scale_observable(full[0]):
        scale = 1.0 + scale_error
        divided = p[:, lengths] / scale[:, None]
        p[:, lengths] = np.where(
            (scale > 0)[:, None], divided, p[:, lengths]
        )  # (a collapsed estimate has scale 0)
    error = (P @ ((p - truth) / param_scale)[:, :, None])[:, :, 0]
    induced = (P @ ((truth - np.stack([f.p0 for f in full])) / param_scale)[:, :, None])[:, :, 0]
    physical = error * param_scale
    for row, e, i, ph in zip(found, error, induced, physical):
        abs_err = float(np.linalg.norm(e))
        row.update(
            {
                "param_error": abs_err,
                "param_error_rel": abs_err / max(float(np.linalg.norm(i)), 1e-300),
                "param_error_lengths": float(np.linalg.norm(ph[lengths])),
                "param_error_angles": 1e3 * float(np.linalg.norm(ph[~lengths])),
            }
        )
