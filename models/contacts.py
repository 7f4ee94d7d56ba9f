"""Several samples of one contact: touches that share a marker were recorded at one contact
point (the probe re-triggered, or the robot backed off and touched the same spot again).  Their
scatter along the plane normal is the touch noise measured without any kinematic model of the
robot's errors ("pure error", the replicate part of the classical lack-of-fit decomposition;
Draper & Smith, *Applied Regression Analysis*, 1998, §2.1), so it is evidence of the noise that
no fit can absorb.  Each contact is then one touch, its samples' mean reading: a fit to the means
is the fit to the samples (the within-contact scatter does not depend on the parameters to first
order), and holding a contact out holds all its samples out, as cross-validation must."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .data import MIN_TOUCHES_PER_PLANE, PlaneSet, TouchSet
from .errors import InputError
from .kinematics import Robot, forward_kinematics
from .planes import fit_planes


@dataclass(frozen=True)
class Samples:
    """The contacts of a touch set whose touches repeat contacts (see the module text).

    ``contacts``: one touch per contact, its samples' mean reading, in order of first sample;
    ``counts``: samples per contact; ``sigma``: one sample's standard deviation along its plane's
    normal, pooled over the contacts (NaN where no contact has two samples); ``dof``: its degrees
    of freedom, samples less contacts."""

    contacts: TouchSet
    counts: np.ndarray
    sigma: float
    dof: int

    @property
    def contact_sigma(self) -> float:
        """The standard deviation of a contact's mean, as a fit of the contacts sees it: sigma
        over the root of the count, its variance averaged over the contacts."""
        return float(self.sigma * np.sqrt(np.mean(1.0 / self.counts)))

    def describe(self, unit: str) -> str:
        """One line: samples, contacts and the scatter's noise level."""
        if not self.dof:
            level = "no contact has two samples, so their scatter says nothing of the noise"
        elif self.sigma == 0:
            level = (
                "the samples of every contact read the same: a scatter below the readings' "
                "resolution says nothing of the noise"
            )
        else:
            level = (
                f"their scatter gives a sample's noise sigma {self.sigma:.4g} {unit} "
                f"({self.dof} degrees of freedom)"
            )
        return (
            f"{int(self.counts.sum())} touches sample {len(self.counts)} contacts (by marker); "
            + level
        )


def combine_samples(robot: Robot, planes: PlaneSet, touches: TouchSet) -> Samples:
    """The contacts of ``touches`` by their markers (see :class:`Samples`).  The scatter is taken
    along each plane's normal, known from ``planes`` or fitted through the nominal tips (a few mm
    of model error tilt it by milliradians, which changes a sample's distance by nothing that
    matters); revolute readings are averaged across a wrap at +-pi.

    Raises
    ------
    InputError
        ``touches`` has no markers, the samples of one contact are on different planes, or a plane
        has fewer than :data:`~.data.MIN_TOUCHES_PER_PLANE` contacts.
    """
    if touches.markers is None:
        raise InputError("the touches have no markers: no contact is sampled twice", field="marker")
    names, first, group = np.unique(touches.markers, return_index=True, return_inverse=True)
    order = np.argsort(first)  # contacts in order of their first sample
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    contact = rank[group]
    counts = np.bincount(contact)
    first_label = touches.labels[first[order]]
    mixed = np.flatnonzero(touches.labels != first_label[contact])
    if len(mixed):
        k = mixed[0]
        raise InputError(
            f"marker {str(touches.markers[k])!r} samples one contact, but its touches are on "
            f"planes {str(first_label[contact[k]])!r} and {str(touches.labels[k])!r}: give each "
            "contact its own "
            "marker",
            file=touches.source,
            line=None if touches.lines is None else int(touches.lines[k]),
            field="marker",
        )
    q = _contact_means(robot, touches.q, contact, first[order], counts)
    lines = None if touches.lines is None else touches.lines[first[order]]
    contacts = TouchSet(first_label, q, touches.source, lines)
    for label, rows in contacts.rows_of.items():
        if len(rows) < MIN_TOUCHES_PER_PLANE:
            raise InputError(
                f"plane {label!r} has {len(rows)} contact(s) (touches sharing a marker are one "
                f"contact); at least {MIN_TOUCHES_PER_PLANE} are needed to constrain a plane",
                file=touches.source,
                field="marker",
            )
    dof = int(len(touches) - len(counts))
    sigma = np.nan
    if dof:
        normals = fit_planes(robot, planes, contacts)
        along = np.array([normals[label][0] for label in touches.labels])
        distance = np.einsum("ij,ij->i", forward_kinematics(robot, touches.q), along)
        deviation = distance - (np.bincount(contact, distance) / counts)[contact]
        sigma = float(np.sqrt(np.sum(deviation**2) / dof))
    return Samples(contacts, counts, sigma, dof)


def _contact_means(robot: Robot, q: np.ndarray, contact, first, counts) -> np.ndarray:
    """Each contact's mean reading: a revolute joint's readings taken relative to the contact's
    ``first`` sample, wrapped to [-pi, pi), so samples either side of +-pi average to one angle."""
    relative = q - q[first][contact]
    revolute = ~np.asarray(robot.is_prismatic, dtype=bool)
    relative[:, revolute] = (relative[:, revolute] + np.pi) % (2 * np.pi) - np.pi
    mean = np.stack([np.bincount(contact, relative[:, j]) for j in range(q.shape[1])], axis=1)
    return q[first] + mean / counts[:, None]
