"""A stand-in for torchvision, put on the path only where none can be imported.

No CPU build of torchvision exists for the torch this project pins (the index's wheels link CUDA),
and LeRobot imports it at module level for images and video only. A dataset of numbers never
reaches it: any use of it here fails loudly, so a test passing with it proves that."""

from . import transforms  # noqa: F401  (lerobot.datasets.utils: `from torchvision import transforms`)

__version__ = "0+stand-in"


def __getattr__(name):
    raise ImportError(f"torchvision.{name}: torchvision is a stand-in here; a dataset of numbers must not need it")
