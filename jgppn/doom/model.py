"""The 3D ViZDoom model: image encoder, maze-design head, and a 2D planner on the prediction.

Shapes (B mazes, S×S cells, O orientations of the mechanism, A actions, H×W images):

- images uint8 ``[B, 4, S, S, 3, H, W]`` (view orientation N, E, W, S; row; column; RGB;
  image row; image column: the ``jgppn.doom`` dataset layout), scaled to [0, 1] per batch;
- :class:`ImageEncoder`: one image ``[N, H, W, 3]`` -> ``[N, 256]``: conv 32 @ k1×k1 stride s1,
  ReLU, conv 64 @ k2×k2 stride s2, ReLU, linear 256, ReLU (paper: 8×8/4, 4×4/2, 256; the
  architecture of Lample & Chaplot 2017). "valid" padding as in PyTorch's default;
- the 4 views of a cell are concatenated (orientation-major, N E W S) to 1024 features, giving
  a ``[B, S, S, 1024]`` map;
- :class:`DesignHead`: conv 3×3 1024 -> 64, ReLU, conv 3×3 64 -> 1 (stride 1, zero "same"
  padding) -> design logits ``[B, S, S]`` (1 = free, as the 2D mazes);
- the planner (``jgppn.models.make_planner``, unchanged) gets ``sigmoid(design logits)`` as its
  maze and the goal map ``[B, O, S, S]`` and returns logits ``[B, A, O, S, S]``. Gradients of
  the policy loss flow through the probability into the encoder (end to end).

Every cell is predicted, walls and the border included; views from wall cells are whatever the
dataset rendered there (``wall_views="inside"``: the camera inside the wall block sees through
it, deterministically; see ``jgppn.doom.render``).

Encoder geometry per image size (:func:`default_geometry`): for H = W a multiple of 16 other
than 16, the first conv scales with the image (kernel H/8, stride H/16: 8/4 at 64, 4/2 at 32),
so every size keeps the paper's 15×15 -> 6×6 feature maps (64·6·6 = 2304 inputs to the
linear layer). At 16×16 that rule would give a 2×2 stride-1 first layer whose cost stays
that of a 64×64 image, so 16×16 uses 4×4 stride 2 then 3×3 stride 2 (7×7 -> 3×3 maps, 576
inputs), about 5× cheaper: the CPU presets' size. Any geometry can be given explicitly.

Parameters: ``{"encoder": ..., "design": ..., "planner": <exactly the 2D planner's tree>}``,
so 2D planner weights can be loaded into (or read out of) the 3D model. Initialisation is
PyTorch's default (U(±1/√fan_in)), like the planners.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from jgppn.models import PlannerConfig, make_planner
from jgppn.models.common import torch_init

NUM_VIEWS = 4  # orientations N, E, W, S rendered at every cell


def conv_out(size: int, kernel: int, stride: int) -> int:
    """Output side of a "valid" convolution."""
    return (size - kernel) // stride + 1


def default_geometry(image_size: int) -> tuple[int, int, int, int]:
    """``(kernel1, stride1, kernel2, stride2)`` of the encoder convs for ``image_size``.

    64 -> (8, 4, 4, 2) (the paper's), 32 -> (4, 2, 4, 2), 16 -> (4, 2, 3, 2); other multiples
    of 16 scale the first conv as (H/8, H/16, 4, 2). See the module docstring.
    """
    if isinstance(image_size, bool) or not isinstance(image_size, int):
        raise ValueError(f"image_size must be an integer, got {image_size!r}")
    if image_size == 16:
        return (4, 2, 3, 2)
    if image_size >= 32 and image_size % 16 == 0:
        return (image_size // 8, image_size // 16, 4, 2)
    raise ValueError(f"no default encoder geometry for {image_size}×{image_size} images (use a "
                     "multiple of 16, or give EncoderConfig kernels/strides explicitly)")


@dataclass(frozen=True)
class EncoderConfig:
    """Image encoder and design head. ``geometry`` None: :func:`default_geometry`."""

    image_size: int = 64
    channels: tuple[int, int] = (32, 64)
    features: int = 256
    geometry: tuple[int, int, int, int] | None = None
    design_channels: int = 64

    def __post_init__(self):
        geometry = self.geometry or default_geometry(self.image_size)
        object.__setattr__(self, "geometry", tuple(int(g) for g in geometry))
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        if len(self.geometry) != 4 or min(self.geometry) < 1:
            raise ValueError(f"geometry must be 4 positive integers, got {self.geometry}")
        if len(self.channels) != 2 or min(self.channels) < 1:
            raise ValueError(f"channels must be 2 positive integers, got {self.channels}")
        for name in ("features", "design_channels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if min(self.feature_maps) < 1:
            raise ValueError(f"geometry {self.geometry} does not fit {self.image_size}×"
                             f"{self.image_size} images")

    @property
    def feature_maps(self) -> tuple[int, int]:
        """Sides of the two conv outputs (15, 6 for the paper's 64×64)."""
        k1, s1, k2, s2 = self.geometry
        first = conv_out(self.image_size, k1, s1)
        return first, conv_out(first, k2, s2)

    @property
    def cell_features(self) -> int:
        """Features per cell: 4 views × ``features`` (1024)."""
        return NUM_VIEWS * self.features


@dataclass(frozen=True)
class DoomModelConfig:
    """The joint model: an encoder/design head and a 2D planner."""

    planner: PlannerConfig = dataclasses.field(default_factory=PlannerConfig)
    encoder: EncoderConfig = dataclasses.field(default_factory=EncoderConfig)


def images_to_float(images: jax.Array) -> jax.Array:
    """uint8 ``[..., 3, H, W]`` -> float32 NHWC ``[..., H, W, 3]`` in [0, 1]."""
    x = jnp.moveaxis(images, -3, -1)
    if jnp.issubdtype(images.dtype, jnp.integer):
        return x.astype(jnp.float32) / 255.0
    return x.astype(jnp.float32)


class ImageEncoder(nn.Module):
    """``[N, H, W, 3]`` float images -> ``[N, features]`` (conv, conv, linear; ReLU each)."""

    config: EncoderConfig

    @nn.compact
    def __call__(self, x):
        c = self.config
        k1, s1, k2, s2 = c.geometry
        c1, c2 = c.channels
        for i, (ch, k, s, cin) in enumerate(((c1, k1, s1, 3), (c2, k2, s2, c1))):
            init = torch_init(cin * k * k)
            x = nn.Conv(ch, (k, k), strides=(s, s), padding="VALID", kernel_init=init,
                        bias_init=init, name=f"conv{i + 1}")(x)
            x = nn.relu(x)
        x = x.reshape(x.shape[0], -1)
        init = torch_init(x.shape[-1])
        return nn.relu(nn.Dense(c.features, kernel_init=init, bias_init=init, name="linear")(x))


class DesignHead(nn.Module):
    """Cell features ``[B, S, S, C]`` -> design logits ``[B, S, S]`` (conv3×3, ReLU, conv3×3)."""

    config: EncoderConfig

    @nn.compact
    def __call__(self, x):
        cin = x.shape[-1]
        for i, (ch, fan_in) in enumerate(((self.config.design_channels, cin * 9),
                                          (1, self.config.design_channels * 9))):
            if i:
                x = nn.relu(x)
            init = torch_init(fan_in)
            x = nn.Conv(ch, (3, 3), padding="SAME", kernel_init=init, bias_init=init,
                        name=f"conv{i + 1}")(x)
        return x[..., 0]


class DoomPlanner(nn.Module):
    """``apply(p, images [B,4,S,S,3,H,W], goal_maps [B,O,S,S], design=None)`` ->
    ``(logits [B,A,O,S,S], design_logits [B,S,S])``.

    ``design`` [B, S, S] (0/1 or probabilities), when given, replaces the predicted
    ``sigmoid(design_logits)`` as the planner's maze (teacher forcing, or a perfect head).
    """

    config: DoomModelConfig

    def setup(self):
        self.encoder = ImageEncoder(self.config.encoder)
        self.design = DesignHead(self.config.encoder)
        self.planner = make_planner(self.config.planner)

    def design_logits(self, images):
        """``[B, 4, S, S, 3, H, W]`` -> ``[B, S, S]``."""
        b, v, s1, s2 = images.shape[:4]
        if v != NUM_VIEWS or s1 != s2 or images.shape[-3] != 3:
            raise ValueError(f"images must be [B, 4, S, S, 3, H, W], got {images.shape}")
        size = self.config.encoder.image_size
        if images.shape[-2:] != (size, size):
            raise ValueError(f"the encoder is configured for {size}×{size} images, got "
                             f"{images.shape[-2]}×{images.shape[-1]}")
        x = images_to_float(images).reshape(b * v * s1 * s2, size, size, 3)
        feats = self.encoder(x).reshape(b, v, s1, s2, -1)
        feats = jnp.moveaxis(feats, 1, -2).reshape(b, s1, s2, -1)  # view-major 4·256 per cell
        return self.design(feats)

    def __call__(self, images, goal_maps, design=None):
        logits_design = self.design_logits(images)
        maze = jax.nn.sigmoid(logits_design) if design is None else design
        return self.planner(maze, goal_maps), logits_design


def make_doom_model(config: DoomModelConfig) -> DoomPlanner:
    """The Flax module of ``config``."""
    return DoomPlanner(config)


def design_bce(design_logits, mazes):
    """Mean binary cross-entropy of logits [B, S, S] against 0/1 mazes [B, S, S] (all cells)."""
    labels = (mazes > 0).astype(jnp.float32)
    return optax.sigmoid_binary_cross_entropy(design_logits, labels).mean()


def design_accuracy(design_logits, mazes):
    """%Acc per maze: fraction of the S·S cells where ``logit > 0`` equals the maze. [B]."""
    hit = (design_logits > 0) == (mazes > 0)
    return hit.reshape(hit.shape[0], -1).mean(axis=1)


def fast_init_key(key) -> jax.Array:
    """An RngBitGenerator ("rbg") key seeded by ``key``'s threefry bits, for parameter init:
    XLA:CPU compiles one threefry sampler per parameter tensor (about 10 s for this model on
    2 cores), an rbg sampler in a fraction of that."""
    return jax.random.wrap_key_data(jax.random.bits(key, (4,), jnp.uint32), impl="rbg")


@partial(jax.jit, static_argnames=("config", "maze_size"))
def init_params(config: DoomModelConfig, key, maze_size: int = 7):
    """Parameters of ``config`` (they do not depend on the maze size; a dummy maze shapes
    them), drawn with :func:`fast_init_key` of ``key``."""
    o, e = config.planner.num_orientations, config.encoder
    images = jnp.zeros((1, NUM_VIEWS, maze_size, maze_size, 3, e.image_size, e.image_size),
                       jnp.uint8)
    goals = jnp.zeros((1, o, maze_size, maze_size), jnp.float32)
    return make_doom_model(config).init(fast_init_key(key), images, goals)["params"]


__all__ = [
    "NUM_VIEWS", "DesignHead", "DoomModelConfig", "DoomPlanner", "EncoderConfig",
    "ImageEncoder", "conv_out", "default_geometry", "design_accuracy", "design_bce",
    "fast_init_key", "images_to_float", "init_params", "make_doom_model",
]
