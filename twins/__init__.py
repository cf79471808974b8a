"""The instruments: digital twins of the Granutools GranuHeap, GranuFlow and GranuDrum
and of the seeds' funnel (Xie 2021), sandglass and discharge-drop (Adilet 2021) and Kratos
DEMPack bulk-density box and poured cone, each behind one protocol
(:class:`twins.common.Twin`), their measurements (:mod:`twins.measure`), the validation
rigs of the engine (:mod:`twins.validation`) and the LIGGGHTS reference runner
(:mod:`twins.liggghts`).

:data:`TWINS` is the registry: name -> :class:`~twins.common.Twin`.  Adding a twin is a
module with a ``TWIN`` and one entry here.
"""

from . import bulk_box, discharge_drop, drum, flow, funnel, heap, poured_cone, sandglass
from .common import Twin

TWINS: dict[str, Twin] = {t.name: t for t in (heap.TWIN, flow.TWIN, drum.TWIN, funnel.TWIN,
                                               bulk_box.TWIN, poured_cone.TWIN, sandglass.TWIN,
                                               discharge_drop.TWIN)}


def get_twin(name: str) -> Twin:
    """The twin called ``name``; ValueError naming the known ones otherwise."""
    if name not in TWINS:
        raise ValueError(f"unknown twin {name!r}; the twins are {', '.join(TWINS)}")
    return TWINS[name]
