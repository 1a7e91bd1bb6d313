"""The image encoder's convolutions in the default (NCHW) and the channels-last memory layout, on
this CPU, in one run: forward on the batch an env step gives (20 images) and a training step on a
minibatch of 160 (forward, backward, Adam), 100 x 100 grayscale.

    python benchmarks/encoder_layout.py
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import os
import time

import torch
from torch import nn
from torchrl.modules import ConvNet


def convnet(channels_last: bool) -> nn.Module:
    net = ConvNet(in_features=1, num_cells=[6, 16], kernel_sizes=5, strides=1, activation_class=nn.ReLU,
                  norm_class=nn.MaxPool2d, norm_kwargs={"kernel_size": 2, "stride": 2})
    return nn.Sequential(net, nn.Linear(7744, 128)).to(memory_format=torch.channels_last) if channels_last else \
        nn.Sequential(net, nn.Linear(7744, 128))


def seconds(fn, repeats: int = 5) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), "?")
    print(f"# {cpu}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads, torch {torch.__version__}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"# {process_settings()}")
    images = torch.rand(1280, 1, 100, 100)
    print("| layout | forward, 64 batches of 20 (s) | training, 8 minibatches of 160 (s) |")
    print("|---|---|---|")
    for channels_last in (False, True):
        net = convnet(channels_last)
        optimizer = torch.optim.Adam(net.parameters())

        def layout(x):
            return x.contiguous(memory_format=torch.channels_last) if channels_last else x

        def forward():
            with torch.no_grad():
                for batch in images.split(20):
                    net(layout(batch))

        def train():
            for batch in images.split(160):
                loss = net(layout(batch)).pow(2).mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()

        print(f"| {'channels-last' if channels_last else 'NCHW (default)'} | {seconds(forward):.3f} | {seconds(train):.3f} |",
              flush=True)


if __name__ == "__main__":
    main()
