"""A second plugin that claims the frontend name ``toy`` and the pass name ``toy_mark`` too."""

from dataclasses import dataclass
from typing import ClassVar

from nn2mip.pipeline import Pass

name = "toy"


def accepts(model) -> bool:
    return False


def lower(model):
    raise NotImplementedError


@dataclass
class ToyMark(Pass):
    name: ClassVar[str] = "toy_mark"

    def run(self, graph):
        return graph, False
