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

Convolutions are computed as matmuls by default (``EncoderConfig.conv_impl="matmul"``; see
:class:`Conv`): XLA:CPU runs real convolutions inside the training loop's ``lax.scan``
30-70× slower than outside it (measured: a batch step of the cpu preset 96 s -> 2.3 s).
``conv_impl="lax"`` uses ``lax.conv_general_dilated`` (same numbers up to rounding).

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
CONV_IMPLS = ("matmul", "lax")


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
    conv_impl: str = "matmul"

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
        if self.conv_impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {self.conv_impl!r}")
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


def conv_valid_matmul(x, kernel, stride: int):
    """"valid" strided cross-correlation as patches @ kernel (im2col):
    ``[N,H,W,Ci] * [k,k,Ci,Co] -> [N,(H-k)//s+1,(W-k)//s+1,Co]``."""
    k = kernel.shape[0]
    o1, o2 = conv_out(x.shape[1], k, stride), conv_out(x.shape[2], k, stride)
    cols = [x[:, u:u + stride * (o1 - 1) + 1:stride, v:v + stride * (o2 - 1) + 1:stride]
            for u in range(k) for v in range(k)]  # (u, v, c) order = HWIO reshaped
    return jnp.dot(jnp.concatenate(cols, axis=-1), kernel.reshape(-1, kernel.shape[-1]))


def conv_same_matmul(x, kernel):
    """Stride-1 zero-"same" cross-correlation (odd k) as one matmul and k·k shifted adds:
    ``y = x @ W[Ci, k·k·Co]``, ``out[i, j] = Σ_uv y[i+u-k//2, j+v-k//2, (u, v)]``."""
    k = kernel.shape[0]
    p, (b, s1, s2, ci), co = k // 2, x.shape, kernel.shape[-1]
    y = jnp.dot(x, jnp.transpose(kernel, (2, 0, 1, 3)).reshape(ci, k * k * co))
    y = jnp.pad(y.reshape(b, s1, s2, k * k, co), ((0, 0), (p, p), (p, p), (0, 0), (0, 0)))
    out = y[:, 0:s1, 0:s2, 0]
    for index in range(1, k * k):
        u, v = divmod(index, k)
        out = out + y[:, u:u + s1, v:v + s2, index]
    return out


def conv_lax(x, kernel, stride: int, padding: str):
    """The same convolutions with ``lax.conv_general_dilated`` (NHWC, HWIO)."""
    return jax.lax.conv_general_dilated(x, kernel, (stride, stride), padding,
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


class Conv(nn.Module):
    """A PyTorch-initialised conv (kernel HWIO ``[k,k,Ci,Co]``, bias ``[Co]``), "VALID"
    (any stride) or "SAME" (stride 1, odd k), computed by ``impl``:

    - "matmul" (default): :func:`conv_valid_matmul` / :func:`conv_same_matmul`. XLA:CPU runs
      convolutions (forward and gradients) inside a loop — the ``lax.scan`` over batches —
      30-70× slower than outside one; matmuls run at full speed everywhere;
    - "lax": ``lax.conv_general_dilated`` (cuDNN on GPUs; same numbers up to rounding).
    """

    features: int
    kernel_size: int
    stride: int = 1
    padding: str = "VALID"
    impl: str = "matmul"

    @nn.compact
    def __call__(self, x):
        k, cin = self.kernel_size, x.shape[-1]
        init = torch_init(cin * k * k)
        kernel = self.param("kernel", init, (k, k, cin, self.features))
        bias = self.param("bias", init, (self.features,))
        if self.impl == "lax":
            y = conv_lax(x, kernel, self.stride, self.padding)
        elif self.padding == "SAME":
            y = conv_same_matmul(x, kernel)
        else:
            y = conv_valid_matmul(x, kernel, self.stride)
        return y + bias


class ImageEncoder(nn.Module):
    """``[N, H, W, 3]`` float images -> ``[N, features]`` (conv, conv, linear; ReLU each)."""

    config: EncoderConfig

    @nn.compact
    def __call__(self, x):
        c = self.config
        k1, s1, k2, s2 = c.geometry
        for i, (ch, k, s) in enumerate(((c.channels[0], k1, s1), (c.channels[1], k2, s2))):
            x = nn.relu(Conv(ch, k, s, "VALID", c.conv_impl, name=f"conv{i + 1}")(x))
        x = x.reshape(x.shape[0], -1)
        init = torch_init(x.shape[-1])
        return nn.relu(nn.Dense(c.features, kernel_init=init, bias_init=init, name="linear")(x))


class DesignHead(nn.Module):
    """Cell features ``[B, S, S, C]`` -> design logits ``[B, S, S]`` (conv3×3, ReLU, conv3×3)."""

    config: EncoderConfig

    @nn.compact
    def __call__(self, x):
        c = self.config
        x = nn.relu(Conv(c.design_channels, 3, 1, "SAME", c.conv_impl, name="conv1")(x))
        return Conv(1, 3, 1, "SAME", c.conv_impl, name="conv2")(x)[..., 0]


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


def design_accuracy(design_logits, mazes, interior: bool = False):
    """%Acc per maze: fraction of the S·S cells where ``logit > 0`` equals the maze. [B].

    ``interior=True`` counts only the (S-2)² cells inside the always-wall border (which
    the full count includes, as the paper's design matrix does: 32 of 81 cells at 9×9).
    """
    hit = (design_logits > 0) == (mazes > 0)
    if interior:
        hit = hit[:, 1:-1, 1:-1]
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
    "CONV_IMPLS", "NUM_VIEWS", "Conv", "DesignHead", "DoomModelConfig", "DoomPlanner",
    "EncoderConfig", "ImageEncoder", "conv_lax", "conv_out", "conv_same_matmul",
    "conv_valid_matmul", "default_geometry", "design_accuracy", "design_bce", "fast_init_key",
    "images_to_float", "init_params", "make_doom_model",
]
