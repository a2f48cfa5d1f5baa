"""Driving plates: rigid groups of particles driven per axis by velocity or by force.

For each plate and axis a:
- drive "velocity": every particle of the plate has v_a = value_a at all times;
- drive "force":    the plate moves rigidly along a with V_a' = V_a + (dt/2) (sum_i F_ia + value_a) / M
                    at each half kick, where F_ia are the model's forces on its particles and M its mass.

The plate's constraint forces do work; the engine books it as ``plate_work`` from the exact
kinetic-energy change of the plate's particles minus the work of the model's own forces on them.
The initial velocities and the plate forces are lattice_solid.engine's (the same for every backend).
"""
from __future__ import annotations

import numpy as np


class PlateSet:
    def __init__(self, plates, mass: np.ndarray):
        self.names = [p.name for p in plates]
        self.index = [np.asarray(p.particles) for p in plates]
        self.velocity_axes = [np.array([m == "velocity" for m in p.drive]) for p in plates]
        self.value = [np.asarray(p.value, float) for p in plates]
        self.total_mass = [float(mass[idx].sum()) for idx in self.index]
        self.shift = np.zeros((len(plates), len(plates[0].value)))  # displacement since the start (the slip)
        self.mask = np.zeros(len(mass), bool)
        for idx in self.index:
            self.mask[idx] = True

    def constrain(self, v_new: np.ndarray, v_old: np.ndarray, F: np.ndarray, half_dt: float) -> None:
        """Overwrite the plate particles' kicked velocities with the driven ones (in place)."""
        for idx, vel, val, M in zip(self.index, self.velocity_axes, self.value, self.total_mass):
            for a in range(v_new.shape[1]):
                if vel[a]:
                    v_new[idx, a] = val[a]
                else:
                    v_new[idx, a] = v_old[idx[0], a] + half_dt * (F[idx, a].sum() + val[a]) / M

    def drifted(self, dx: np.ndarray) -> None:
        """Book a drift dx (N, d) = dt v: each plate moves rigidly by its first particle's dx, so
        ``shift`` is the sum of dt V over the drifts, unwrapped across periodic axes."""
        for k, idx in enumerate(self.index):
            self.shift[k] += dx[idx[0]]

    def inverse_mass(self, inv_m: np.ndarray) -> np.ndarray:
        """Per-DOF inverse masses (N, d) as the friction solve sees them: 0 along velocity-driven
        axes, 1/M_plate along force-driven ones (each contact sees the plate's whole inertia)."""
        inv_m = inv_m.copy()
        for idx, vel, M in zip(self.index, self.velocity_axes, self.total_mass):
            for a in range(inv_m.shape[1]):
                inv_m[idx, a] = 0.0 if vel[a] else 1.0 / M
        return inv_m
