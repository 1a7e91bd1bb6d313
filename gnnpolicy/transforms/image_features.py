"""``ImageFeatures``: an image encoder's features of the env's camera image, in every observation."""

from __future__ import annotations

import torch
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["ImageFeatures", "pixels_to_image"]


def pixels_to_image(pixels: torch.Tensor) -> torch.Tensor:
    """The env's ``pixels`` ``[*B, H, W, C]`` uint8 to ``[*B, C, H, W]`` floats in [0, 1], the
    layout of TorchRL's ``ToTensorImage`` (batches keep the uint8 images, 4x smaller)."""
    return pixels.movedim(-1, -3).float().div(255.0)


class ImageFeatures(Transform):
    """Writes ``out_key`` (``image_feature``, ``[*B, encoder.features]``) from ``in_key``
    (``pixels``, ``[*B, H, W, C]`` uint8) at every reset and step, with ``encoder``'s current
    weights (the module itself, not a copy, wherever it is: the images go to its device and the
    features come back to the env's) and without gradient: a training batch's features
    are computed once, when it is collected, and the encoder trains on its own. A copy of the
    transform (``clone()``, an env sent to another process: ``ParallelEnv``, a multi-process
    collector's workers) holds a copy of the encoder whose weights no longer follow its
    training; there, send the encoder's weights along with the policy's.

    Example:
        >>> import gnnpolicy
        >>> from gnnpolicy.nn import ImageEncoder
        >>> env = gnnpolicy.make_env("gnnpolicy/PlanarReach-v0", num_envs=2, normalize=None)  # doctest: +SKIP
        >>> env.append_transform(ImageFeatures(ImageEncoder()))  # doctest: +SKIP
        >>> env.reset()["image_feature"].shape  # doctest: +SKIP
        torch.Size([2, 128])
    """

    def __init__(self, encoder: nn.Module, in_key: str = "pixels", out_key: str = "image_feature"):
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        # Held, not registered as a submodule: moving the env (a collector puts it on its env
        # device) must not move the encoder, which trains where the networks are, and the
        # encoder's weights are the policy's, not the env's state.
        self.__dict__["encoder"] = encoder

    @torch.no_grad()
    def _apply_transform(self, pixels: torch.Tensor) -> torch.Tensor:
        weight = next(self.encoder.parameters())
        return self.encoder(pixels_to_image(pixels.to(weight.device))).to(pixels.device)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        in_key, out_key = self.in_keys[0], self.out_keys[0]
        if in_key not in observation_spec.keys():
            raise KeyError(f"ImageFeatures reads {in_key!r}, which this env does not write (it has "
                           f"{sorted(observation_spec.keys())}); make the env with its camera images")
        shape = observation_spec[in_key].shape[:-3]
        observation_spec[out_key] = Unbounded(shape=(*shape, self.encoder.features), device=observation_spec.device)
        return observation_spec
