"""The equal-weight average of the networks at epoch ends (``TrainOptions.average_from``):
stochastic weight averaging over the epochs, written as ``average.pth``."""

from __future__ import annotations

from pathlib import Path

from torch import nn
from torch.optim import swa_utils

from frontend.errors import CheckpointError


class EpochAverage:
    """The running mean of the networks (weights and batch-norm statistics) at the end of every
    epoch from ``start`` on (0 = off). Training itself never uses it.

    Attributes:
        epochs: the (1-based) epochs averaged so far.
        model: the averaged networks (an ``AveragedModel``; its ``module`` is the network
            pair), None before the first averaged epoch.
    """

    def __init__(self, start: int):
        self.start = start
        self.epochs: list[int] = []
        self.model: swa_utils.AveragedModel | None = None

    def due(self, epoch: int) -> bool:
        """Whether the networks at the end of ``epoch`` (1-based) join the average."""
        return bool(self.start) and epoch >= self.start

    def add(self, net: nn.Module, epoch: int) -> None:
        """Average in ``net`` as it is at the end of ``epoch``."""
        if self.model is None:
            self.model = swa_utils.AveragedModel(net, use_buffers=True)
        self.model.update_parameters(net)
        self.epochs.append(epoch)

    def state(self) -> dict:
        """The entries of ``resume.pt`` that continue the average ({} before it starts)."""
        if self.model is None:
            return {}
        return {"average": self.model.state_dict(), "average_epochs": self.epochs}

    def restore(self, state: dict, src: Path, net: nn.Module) -> None:
        """Continue the average saved in a training state of the networks ``net``.

        Raises:
            CheckpointError: the saved average starts at another epoch, or the run kept none
                and is already past ``start``.
        """
        if not self.start:
            return
        if "average" in state:
            if state["average_epochs"] and state["average_epochs"][0] != self.start:
                raise CheckpointError(
                    f"{src}: average.pth of this run averages epochs from {state['average_epochs'][0]}, "
                    f"not from {self.start} (train.average_from); resume with the same value"
                )
            self.model = swa_utils.AveragedModel(net, use_buffers=True)
            self.model.load_state_dict(state["average"])
            self.epochs = list(state["average_epochs"])
        elif state["epoch"] >= self.start:
            raise CheckpointError(
                f"{src}: this run kept no average of its epochs (train.average_from was off) and is past "
                f"epoch {self.start}; average its epoch files instead (scslam weights average)"
            )
