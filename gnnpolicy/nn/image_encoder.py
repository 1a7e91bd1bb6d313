"""CNN-GN's image encoder (Oliva et al.): camera image -> image feature, with the target-prediction
head that trains it on its own, by an auxiliary supervised loss."""

from __future__ import annotations

import torch
from torch import nn
from torchrl.modules import ConvNet

__all__ = ["ImageEncoder", "TargetHead"]


class ImageEncoder(nn.Module):
    """Two blocks of a 5x5 convolution (6, then 16 filters, stride 1), ReLU and 2x2 max pooling
    (TorchRL's ``ConvNet``), flattened, then ``Linear(-> features)`` and ReLU: the image feature.

    Shapes: ``[*B, C, H, W]`` float (TorchRL's ``ToTensorImage`` layout, values in [0, 1]) ->
    ``[*B, features]``. At 100 x 100 the flattened size is 16 x 22 x 22 = 7744, as in the paper.

    Example:
        >>> encoder = ImageEncoder(image_size=100)
        >>> encoder(torch.rand(4, 1, 100, 100)).shape
        torch.Size([4, 128])
    """

    def __init__(self, in_channels: int = 1, image_size: int = 100, features: int = 128):
        super().__init__()
        if image_size < 16:
            raise ValueError(f"image_size={image_size}: the two 5x5 convolutions and poolings need at least 16 pixels")
        self.conv = ConvNet(in_features=in_channels, num_cells=[6, 16], kernel_sizes=5, strides=1,
                            activation_class=nn.ReLU, norm_class=nn.MaxPool2d,
                            norm_kwargs={"kernel_size": 2, "stride": 2})
        # channels-last: oneDNN's CPU convolutions are faster in that layout at these few channels.
        self.conv.to(memory_format=torch.channels_last)
        side = ((image_size - 4) // 2 - 4) // 2
        self.flat_size = 16 * side * side
        self.fc = nn.Linear(self.flat_size, features)
        self.in_channels, self.image_size, self.features = in_channels, image_size, features

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.dim() < 3 or tuple(image.shape[-3:]) != (self.in_channels, self.image_size, self.image_size):
            raise ValueError(f"the encoder reads images [..., {self.in_channels}, {self.image_size}, {self.image_size}] "
                             f"(channels first, as TorchRL's ToTensorImage writes them), got {tuple(image.shape)}")
        batch = image.shape[:-3]
        out = self.conv(image.reshape(-1, *image.shape[-3:]).contiguous(memory_format=torch.channels_last))
        return torch.relu(self.fc(out)).reshape(*batch, self.features)

    def reset_parameters(self) -> None:
        for module in self.modules():
            if isinstance(module, (nn.Conv2d, nn.Linear)):
                module.reset_parameters()


class TargetHead(nn.Module):
    """The training-only head: ``Linear(features -> 84)``, ReLU, ``Linear(84 -> 2)``, tanh: the
    target's normalised (x, y). Shapes: ``[*B, features]`` -> ``[*B, 2]``."""

    def __init__(self, features: int = 128, hidden: int = 84, outputs: int = 2):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(features, hidden), nn.ReLU(), nn.Linear(hidden, outputs), nn.Tanh())

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)
