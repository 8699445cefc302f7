"""Feature extractors for MAgent grid observations."""

from typing import Sequence

import gymnasium as gym
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_coolman.common.precision import PRECISIONS, autocast, resolve_precision


class GridCNN(BaseFeaturesExtractor):
    """
    The encoder of the CooLMAN paper's Table 3: three convolutional layers, then dense layers 512 -> 128.

    MAgent observations are small (13 x 13 view), channels last and float valued in [0, 2], so SB3's
    ``NatureCNN`` (which needs at least 36 x 36 uint8 images, channels first) does not apply. This extractor
    takes the observation as it comes from the environment and moves the channels itself.

    With the default arguments on a (13, 13, 9) observation it has about 0.9M parameters.

    Shapes:
        - observations: (batch, height, width, channels) when ``channels_last`` else (batch, channels, height, width)
        - output: (batch, features_dim)

    :param observation_space: a 3-D ``Box`` observation space.
    :param features_dim: size of the output (Table 3: 128).
    :param conv_channels: number of filters of each of the convolutional layers (3 x 3 kernels, no padding).
    :param hidden_dim: size of the dense layer between the convolutions and the output (Table 3: 512).
    :param channels_last: whether observations are (H, W, C) as MAgent gives them. ``None`` guesses from the
        space: the smallest axis is the channel axis.
    :param precision: autocast of the encoder itself (see :mod:`sb3_coolman.common.precision`): ``"fp32"``
        (default: none; CoolmanPPO and DGN set their encoders' autocast with their own ``precision`` argument),
        ``"auto"`` or ``"bf16"``. This is how SB3's PPO and DQN (and the frozen DQN opponent) get the fast path:
        ``policy_kwargs=dict(features_extractor_class=GridCNN, features_extractor_kwargs=dict(precision="auto"))``.
        The output is float32 either way.
    """

    def __init__(
        self,
        observation_space: gym.Space,
        features_dim: int = 128,
        conv_channels: Sequence[int] = (32, 32, 32),
        hidden_dim: int = 512,
        channels_last: bool = None,
        precision: str = "fp32",
    ) -> None:
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(
                f"GridCNN needs a 3-D Box observation space (height, width, channels), got {observation_space}. "
                "For flat observations use the MlpPolicy (or features_extractor_class=FlattenExtractor)."
            )
        super().__init__(observation_space, features_dim)
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}.")
        self.precision = precision
        shape = observation_space.shape
        if channels_last is None:
            channels_last = shape[-1] <= min(shape[0], shape[1])
        self.channels_last = channels_last
        n_input_channels, height, width = (shape[2], shape[0], shape[1]) if channels_last else shape
        n_conv = len(conv_channels)
        if min(height, width) <= 2 * n_conv:
            raise ValueError(
                f"GridCNN with {n_conv} unpadded 3x3 convolutions needs a view larger than {2 * n_conv} x {2 * n_conv}, "
                f"got {height} x {width}; pass fewer conv_channels."
            )
        layers: list[nn.Module] = []
        in_channels = n_input_channels
        for out_channels in conv_channels:
            # in place: a convolution's backward needs its input and weight, not its output, so the ReLU may overwrite
            # it (one allocation less per layer)
            layers += [nn.Conv2d(in_channels, out_channels, kernel_size=3), nn.ReLU(inplace=True)]
            in_channels = out_channels
        layers.append(nn.Flatten())
        self.cnn = nn.Sequential(*layers)
        n_flatten = in_channels * (height - 2 * n_conv) * (width - 2 * n_conv)
        self.linear = nn.Sequential(
            nn.Linear(n_flatten, hidden_dim),
            nn.ReLU(inplace=True),
            nn.Linear(hidden_dim, features_dim),
            nn.ReLU(inplace=True),
        )

    def forward(self, observations: th.Tensor) -> th.Tensor:
        if self.channels_last:
            # (batch, H, W, C) -> (batch, C, H, W) for Conv2d
            observations = observations.permute(0, 3, 1, 2)
        if self.precision == "fp32":
            return self.linear(self.cnn(observations))
        # resolved at every call: the device is known only once the module has been moved
        with autocast(observations.device, resolve_precision(self.precision, observations.device)):
            features = self.linear(self.cnn(observations))
        return features.float()
