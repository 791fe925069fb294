"""Configuration of the grasp-weight model and of the Trend loss; saved in every checkpoint.

Units inside the model: weights are divided by ``weight_scale_g`` and times by
``time_unit_s`` (by default the median interval between two grasps of the training data, so a
"step" is one typical grasp cycle); depths stay in mm; footprint volumes are divided by
``volume_scale_mm3``.

The raw feature vector of an image, by ``inputs`` (K = ``knots``, a_k the head's knot depths):

    cnn:    [F(x); level]                                    feature_dim + 1 values
    volume: [level; V(a_k) / s_V; V_cut(a_k) / s_V]          1 + 2 K values
    both:   [F(x); level; V(a_k) / s_V; V_cut(a_k) / s_V]    feature_dim + 1 + 2 K values
    law:    [level; V(a_k) / s_V; V_cut(a_k) / s_V]          1 + 2 K values (as volume)

With ``law`` G is the volume law with the Trend inside it (`head` docstring): the MLP on
[f; z] gives a gain g and a capacity c of mu_k = g c (1 - exp(-v_k / c)) (v_k = V(a_k) / s_V
before the normalisation), a bounded residual on it and sigma.

(V, V_cut: `trendid_ros.core.volume`, from the native-resolution image and the cell
calibration; s_V = ``volume_scale_mm3``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from trendid_ros.core.model.errors import ModelConfigError

MODEL_INPUTS = ('both', 'volume', 'cnn', 'law')
"""What G sees of an image besides z (module docstring): the CNN's features and the footprint
volumes, the volumes alone, the CNN's features alone (the model before volumes), or the
volumes alone through the volume law (`head`)."""
LAW_INPUTS = 'law'
"""The `MODEL_INPUTS` value whose G is the volume law (`ModelConfig.uses_law`)."""
AUTO_INPUTS = 'auto'
"""``ModelConfig.inputs`` of a training request that lets training pick the inputs on the
training sessions (`selection`); a trained model's config never holds it."""
INPUT_CHOICES = (AUTO_INPUTS, *MODEL_INPUTS)
"""Every accepted value of ``ModelConfig.inputs``."""


@dataclass(frozen=True)
class TrendLossConfig:
    """Weights and scales of the Trend loss (training and estimation use the same terms).

    L = alpha L_obs + beta L_eps + gamma L_v + zeta L_p  (+ eta L_0 at estimation), with

        L_obs = sum_i (y_i - mu_i)^2 / sigma_i^2 + log(2 pi sigma_i^2)
        L_eps = sum_i ||eps_i||^2 / (sigma_eps^2 dt_i)
        L_v   = sum_i ||z_i - z_{i-1}||^2 / (sigma_v^2 dt_i)
        L_p   = sum_i 1 - cos(zdot_i, zdot_{i-1}),  cos(a, b) = a.b / (|a|_c |b|_c),
                |a|_c = sqrt(|a|^2 + cos_eps^2)  (0 at zero velocity: no NaN, no gradient)
        L_0   = (Z_0 - m_0)^T S_0^-1 (Z_0 - m_0)   population prior of a new session's start

    L with alpha = 1 is twice the negative log posterior, so eps_i ~ N(0, sigma_eps^2 dt_i /
    beta), which estimation uses as process noise, and the Laplace covariance is 2 H^-1.
    """

    alpha: float = 1.0
    """Weight of the Gaussian NLL of the observed weights, L_obs."""
    beta: float = 100.0
    """Weight of the process-noise prior L_eps."""
    gamma: float = 1000.0
    """Weight of the velocity prior L_v."""
    zeta: float = 1000.0
    """Weight of the direction-persistence prior L_p."""
    eta: float = 1.0
    """Weight of the population prior L_0 on a new session's start state (estimation only)."""
    sigma_eps: float = 0.01
    """Scale of the process noise: eps_i ~ N(0, sigma_eps^2 dt_i / beta), Trend units."""
    sigma_v: float = 1.5
    """Scale of the Trend velocity: over a span T of time units L_v acts as a prior
    N(0, sigma_v^2 / (2 gamma T)) on a constant velocity (1.5: ~0.005 per unit for T = 45,
    a drift of ~0.2 over a session, where z spans ~2 across sessions)."""
    cos_eps: float = 1e-7
    """Velocity magnitude below which the cosine of L_p fades to 0, Trend units per time unit
    (far below real velocities, so that 1 - cos does not also penalise slow ones)."""
    min_dt: float = 0.05
    """Smallest time step used in the priors, time units (simultaneous grasps)."""

    def __post_init__(self) -> None:
        for name in ('alpha', 'beta', 'gamma', 'zeta'):
            if getattr(self, name) < 0:
                raise ModelConfigError(f'trend loss weight {name} must be >= 0')
        if not self.eta > 0:
            raise ModelConfigError('the population prior weight eta must be > 0')
        for name in ('sigma_eps', 'sigma_v', 'cos_eps', 'min_dt'):
            if not getattr(self, name) > 0:
                raise ModelConfigError(f'trend loss scale {name} must be > 0')

    @property
    def process_noise_rate(self) -> float:
        """Velocity noise variance per time unit q = sigma_eps^2 / beta (0 if beta = 0)."""
        return self.sigma_eps**2 / self.beta if self.beta > 0 else 0.0


@dataclass(frozen=True)
class ModelConfig:
    """Architecture, input normalisation and output ranges of F and G."""

    inputs: str = 'both'
    """What G sees of an image (`MODEL_INPUTS`, module docstring): ``both`` (CNN features and
    footprint volumes), ``volume`` (volumes and the surface level, no CNN: F is kept untrained
    so that every checkpoint has the same layout), ``cnn`` (CNN features and level only; what
    a checkpoint from before this field is), ``law`` (the volume features of ``volume``, G
    the volume law with a learned gain, capacity and bounded residual: `head`). ``auto``
    (`AUTO_INPUTS`) is a training request, the default of `TrainConfig.model`: training picks
    one of the others on held-out training sessions (`selection`); a model (and so a
    checkpoint) always has one of the four, and the properties below refuse ``auto``."""
    volume_scale_mm3: float = 30000.0
    """Volume unit s_V, mm^3 (set at training to the training images' mean V at the deepest
    knot, so that the volume features are ~0..1 before the feature normalisation)."""
    input_px: int = 32
    """Side of the square network input; images are centre-cropped square and resized to it."""
    region_mm: float = 0.0
    """Side of the square of tray the training images' centre crop covered, mm (side px x the
    sessions' ``mm_per_px`` fact); the node checks a camera region's scale against it. 0:
    unknown (a checkpoint from before this field, or data without the fact): not checked."""
    depth_scale_mm: float = 10.0
    """Relief scale: x = (D - m) / depth_scale_mm, m the local surface distance (preprocess)."""
    surface_patch: float = 0.1
    """Side of the central patch whose median depth is the local surface m, fraction of the
    image side."""
    level_scale_mm: float = 20.0
    """Scale of the surface-level feature (median D - level_ref_mm) / level_scale_mm."""
    level_ref_mm: float = 0.0
    """Reference surface distance, mm (set from the training images' median)."""
    channels: tuple[int, ...] = (16, 32, 48, 64)
    """Channels of the stem conv and of each depthwise-separable block (stride 2, then 1)."""
    bottleneck: int = 8
    """Channels of the 1x1 conv before the flatten of F (fewer weights to overfit)."""
    feature_dim: int = 16
    """Dimension of the CNN's output F(x) (the feature vector f adds the surface level and, with
    volumes, 2 K values: `feature_size`)."""
    trend_dim: int = 2
    """Dimension d of the Trend ID z (0: no Trend input, the no-trend baseline)."""
    hidden: int = 64
    """Width of the two hidden layers of G."""
    law_residual: float = 0.3
    """Bound b of the law head's residual (inputs ``law``, `head`): each knot increment of
    the law is scaled by 1 + b tanh(u), so mu stays within (1 -+ b) of the law's value
    (0: the bare law, the no-residual ablation); unused by the other inputs."""
    law_capacity_trend: bool = True
    """Law head: whether the capacity c is a function of [f; z] (True) or of [f; 0] (False:
    the Trend moves the gain and the residual, not the capacity; the no-Trend-in-C
    ablation); unused by the other inputs."""
    knots: int = 9
    """Number of depth knots of G's piecewise-linear mean and std curves."""
    depth_min_mm: float = 10.0
    """Smallest depth of the knot grid, mm (set from the training data); depths are clamped."""
    depth_max_mm: float = 50.0
    """Largest depth of the knot grid, mm (set from the training data)."""
    weight_scale_g: float = 5.0
    """Weight unit of G, g (set to the training data's mean weight)."""
    sigma_min: float = 0.02
    """Lower bound of sigma in weight units."""
    sigma_max: float = 1.5
    """Upper bound of sigma in weight units."""
    sigma_scale: float = 1.0
    """Calibration c of sigma (its bounds become c sigma_min, c sigma_max): set at training
    to the RMS standardised residual of the held-out validation grasps."""
    time_unit_s: float = 30.0
    """Time unit of the Trend dynamics, s (set to the training data's median grasp interval)."""
    trend_loss: TrendLossConfig = field(default_factory=TrendLossConfig)
    """Loss weights and scales of the Trend state-space."""

    def __post_init__(self) -> None:
        if self.inputs not in INPUT_CHOICES:
            raise ModelConfigError(f'inputs must be one of {INPUT_CHOICES}, got {self.inputs!r}')
        if self.input_px < 8 or self.input_px % 8:
            raise ModelConfigError(f'input_px must be a multiple of 8 >= 8, got {self.input_px}')
        if len(self.channels) < 2 or min(self.channels) < 1:
            raise ModelConfigError(f'channels needs >= 2 positive entries, got {self.channels}')
        if min(self.feature_dim, self.hidden, self.bottleneck) < 1 or self.trend_dim < 0:
            raise ModelConfigError('need feature_dim, hidden, bottleneck >= 1, trend_dim >= 0')
        if self.knots < 2 or not 0 < self.surface_patch <= 1:
            raise ModelConfigError('need knots >= 2 and 0 < surface_patch <= 1')
        if not self.depth_min_mm < self.depth_max_mm:
            raise ModelConfigError(
                f'depth range {self.depth_min_mm}..{self.depth_max_mm} mm is empty'
            )
        if not 0 < self.sigma_min < self.sigma_max:
            raise ModelConfigError('need 0 < sigma_min < sigma_max')
        positive = (
            'depth_scale_mm',
            'level_scale_mm',
            'weight_scale_g',
            'time_unit_s',
            'sigma_scale',
            'volume_scale_mm3',
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ModelConfigError(f'{name} must be > 0')
        if not 0 <= self.law_residual < 1:
            raise ModelConfigError(f'law_residual must be in [0, 1), got {self.law_residual}')
        if not self.region_mm >= 0:
            raise ModelConfigError(f'region_mm must be >= 0 (0: unknown), got {self.region_mm}')

    @property
    def uses_cnn(self) -> bool:
        """Whether f holds the CNN's features F(x)."""
        return self._concrete() not in ('volume', LAW_INPUTS)

    @property
    def uses_volume(self) -> bool:
        """Whether f holds the footprint volumes (and so needs a cell calibration)."""
        return self._concrete() != 'cnn'

    @property
    def uses_law(self) -> bool:
        """Whether G is the volume law (inputs ``law``, `head`)."""
        return self._concrete() == LAW_INPUTS

    def _concrete(self) -> str:
        """``inputs``; ModelConfigError for the training request ``auto``."""
        if self.inputs == AUTO_INPUTS:
            raise ModelConfigError(
                "inputs 'auto' is a training request (select_and_train picks the inputs on "
                'held-out training sessions), not a model layout: a model has inputs '
                f'{" | ".join(MODEL_INPUTS)}'
            )
        return self.inputs

    @property
    def feature_size(self) -> int:
        """Df: length of the feature vector f (module docstring)."""
        cnn = self.feature_dim if self.uses_cnn else 0
        return cnn + 1 + (2 * self.knots if self.uses_volume else 0)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of numbers, strings and lists (what a checkpoint stores)."""
        out = dataclasses.asdict(self)
        out['channels'] = list(self.channels)
        return out

    @staticmethod
    def from_dict(raw: object) -> ModelConfig:
        """Inverse of `to_dict`; unknown or mistyped fields raise ModelConfigError."""
        if not isinstance(raw, dict):
            raise ModelConfigError(f'model config must be a dict, got {type(raw).__name__}')
        raw = dict(raw)
        loss = raw.pop('trend_loss', {})
        if not isinstance(loss, dict):
            raise ModelConfigError('trend_loss must be a dict')
        if 'channels' in raw:
            if not isinstance(raw['channels'], list | tuple):
                raise ModelConfigError('channels must be a list of ints')
            raw['channels'] = tuple(raw['channels'])
        return ModelConfig(
            **_typed(ModelConfig, raw), trend_loss=TrendLossConfig(**_typed(TrendLossConfig, loss))
        )


def _typed(cls: type, raw: dict[str, Any]) -> dict[str, Any]:
    """Check names and scalar types of raw fields against a dataclass."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != 'trend_loss'}
    unknown = sorted(set(raw) - set(fields))
    if unknown:
        raise ModelConfigError(f'unknown {cls.__name__} fields {unknown}')
    out: dict[str, Any] = {}
    for name, value in raw.items():
        default = getattr(cls(), name)
        if isinstance(default, str):
            if not isinstance(value, str):
                raise ModelConfigError(f'{cls.__name__}.{name} must be a string, got {value!r}')
            out[name] = value
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ModelConfigError(
                    f'{cls.__name__}.{name} must be true or false, got {value!r}'
                )
            out[name] = value
        elif isinstance(default, tuple):
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
                raise ModelConfigError(f'{cls.__name__}.{name} must hold ints')
            out[name] = tuple(int(v) for v in value)
        elif isinstance(default, int) and not isinstance(default, bool):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ModelConfigError(f'{cls.__name__}.{name} must be an int, got {value!r}')
            out[name] = value
        else:
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ModelConfigError(f'{cls.__name__}.{name} must be a number, got {value!r}')
            out[name] = float(value)
    return out
