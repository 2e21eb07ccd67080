"""A second plugin that claims the frontend name ``toy`` too."""

name = "toy"


def accepts(model) -> bool:
    return False


def lower(model):
    raise NotImplementedError
