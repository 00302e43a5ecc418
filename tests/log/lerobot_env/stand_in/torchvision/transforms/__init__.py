"""See torchvision/__init__.py: nothing here may be used."""


def __getattr__(name):
    raise ImportError(f"torchvision.transforms.{name}: torchvision is a stand-in here; a dataset of numbers must not need it")
