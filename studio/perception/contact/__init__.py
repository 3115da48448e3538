"""Contact windows: when the hand holds the object, with the cue that decided each window.

Two models (``perception.contact.model``): ``"3d"`` (default where depth exists) fuses the hand-object gap
in 3D from depth (:mod:`.proximity`), the hand slowing and the object moving with it (:mod:`.motion`) and
the hand closing (:mod:`.aperture`) into windows with a kind, confidence and cue (:mod:`.decide`);
``"boxes"`` is the thesis' box-overlap rule with its refinement (:mod:`.boxes`), also one input of the
3D model. Settings: :mod:`.settings`. Every name of the former ``studio.perception.contact`` module is
importable from here.
"""

from studio.perception.contact.boxes import *  # noqa: F401,F403
from studio.perception.contact.boxes import (_arrive, _box_change, _box_rest, _leave,  # noqa: F401
                                             _part_rest_memo, _plateau_end, _plateau_start, _refine_end,
                                             _REST_MEMO, _runs)
from studio.perception.contact.decide import Contact, ContactInputs, contacts_3d  # noqa: F401
from studio.perception.contact.proximity import (CameraPlane, DepthBlobHands, HandPointSource,  # noqa: F401
                                                 ObjectMask, ProximityTrack, proximity_track)
from studio.perception.contact.settings import ContactModel, ContactSettings, OverlapMode  # noqa: F401
