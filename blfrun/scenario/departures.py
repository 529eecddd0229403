"""The ``[departures]`` section of the scenario format: realistic departures from the paper's setting.

Only the schema lives here (beside :mod:`blfrun.core.sections`, :mod:`blfrun.scenario.forces` and
:mod:`blfrun.scenario.trajectories`):
pydantic models that validate a scenario's tables, with the same closest-key errors as every other section.
What the departures do to the loop is :mod:`blfrun.model.departed` (the blocks) and :mod:`blfrun.sim.sampled`
(the controller at a sample rate); what they mean for Theorem 1 is :mod:`blfrun.results.departures_summary`.
Each departure is optional and off by default::

    [departures]
    sample_rate = 200.0            # Hz: controller at a sample rate, zero-order hold on τ
    force_bias = [0.5, 0.0]        # N: constant bias on the measured f_e
    torque_limit = [4.0, 2.0]      # N·m per joint: the plant receives clip(τ, −limit, limit)

    [departures.noise]             # Gaussian sensor noise, drawn at each controller sample (needs sample_rate)
    x = 1e-5                       # std on x (m), per axis
    dx = 1e-4                      # std on ẋ (m/s)
    f_e = 0.05                     # std on f_e (N)
    seed = 1

    [departures.friction]          # unmodelled joint friction in the plant (not in the regressor)
    viscous = [0.05, 0.05]         # N·m·s/rad per joint
    coulomb = [0.02, 0.02]         # N·m per joint, smoothed as τ_c tanh(q̇ / smoothing)

    [departures.spike]             # a raised-cosine force pulse added to the true force, beyond F_e
    time = 15.0                    # s, start
    duration = 0.2                 # s
    amplitude = [0.0, 10.0]        # N, peak per axis
    measured = true                # the force sensor sees it (false: an unmeasured disturbance)
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from blfrun.core.sections import AxisValues, PositiveAxisValues, Section

__all__ = ["DeparturesConfig", "NoiseConfig", "FrictionConfig", "SpikeConfig"]

NonNegativeAxisValues = Annotated[float, Field(ge=0)] | list[Annotated[float, Field(ge=0)]]


class NoiseConfig(Section):
    """Gaussian sensor noise, drawn independently at every controller sample (needs ``sample_rate``)."""

    x: NonNegativeAxisValues = Field(0.0, description="Standard deviation of the noise on the measured x (m).")
    dx: NonNegativeAxisValues = Field(0.0, description="Standard deviation of the noise on the measured ẋ (m/s).")
    f_e: NonNegativeAxisValues = Field(0.0, description="Standard deviation of the noise on the measured f_e (N).")
    seed: int = Field(0, ge=0, description="Seed of the noise generator (same seed, same noise, bit for bit).")


class FrictionConfig(Section):
    """Joint friction in the plant that the controller's regressor does not model."""

    viscous: NonNegativeAxisValues = Field(0.0, description="Viscous coefficient per joint (N·m·s/rad).")
    coulomb: NonNegativeAxisValues = Field(0.0, description="Coulomb level τ_c per joint (N·m).")
    smoothing: float = Field(
        0.01, gt=0, description="Velocity scale v_s of the smooth Coulomb law τ_c tanh(q̇/v_s) (rad/s)."
    )


class SpikeConfig(Section):
    """A raised-cosine force pulse added to the true interaction force (beyond the F_e of the force profile)."""

    time: float = Field(15.0, ge=0, description="Start of the spike (s).")
    duration: float = Field(0.2, gt=0, description="Length of the spike (s); the peak is at its middle.")
    amplitude: AxisValues = Field(description="Peak force per task axis (N).")
    measured: bool = Field(
        True, description="true: the force sensor measures the spike; false: an unmeasured disturbance."
    )


class DeparturesConfig(Section):
    """Realistic departures from the paper (each off unless given; see :mod:`blfrun.model.departed`)."""

    sample_rate: float | None = Field(
        None, gt=0, description="Controller rate (Hz): zero-order hold on τ, states advanced once per sample."
    )
    noise: NoiseConfig | None = Field(None, description="Sensor noise on x, ẋ and f_e (needs `sample_rate`).")
    force_bias: AxisValues | None = Field(None, description="Constant bias on the measured f_e (N), per axis.")
    friction: FrictionConfig | None = Field(None, description="Unmodelled joint friction in the plant.")
    torque_limit: PositiveAxisValues | None = Field(
        None, description="Actuator limits |τ_i| ≤ limit_i per joint (N·m); the plant receives the clipped τ."
    )
    spike: SpikeConfig | None = Field(None, description="A force spike beyond the F_e bound.")

    @model_validator(mode="after")
    def _noise_needs_samples(self) -> DeparturesConfig:
        if self.noise is not None and self.sample_rate is None:
            raise ValueError(
                "noise is drawn at each controller sample: set departures.sample_rate too (e.g. 1000.0 Hz)"
            )
        return self

    @property
    def active(self) -> bool:
        """True when any departure is switched on."""
        return any(getattr(self, k) is not None for k in type(self).model_fields)
