"""``--into RS.dcm``: a new RTSTRUCT holding every ROI of an existing one, unchanged, plus
the ROIs of another (as rt-utils' ``RTStructBuilder.create_from`` + ``add_roi`` does).

Both must be on the same Frame of Reference. A new ROI whose name (case-insensitively) is
already an ROI of the existing RTSTRUCT is an error unless ``replace`` names it: then the
existing ROI is left out and the new one takes its place. New ROIs keep their numbers
where the existing RTSTRUCT does not use them, else get the next free ones.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import pydicom
from pydicom.sequence import Sequence as DicomSequence

from rotflow_cli import __version__
from rotflow_cli.errors import InputError

__all__ = ["merge_into"]


def _frame(ds) -> str:
    uids = {str(s.get("ReferencedFrameOfReferenceUID", "")) for s in ds.get("StructureSetROISequence", [])}
    uids |= {str(f.get("FrameOfReferenceUID", "")) for f in ds.get("ReferencedFrameOfReferenceSequence", [])}
    uids.discard("")
    return next(iter(sorted(uids)), "")


def merge_into(into: Path | str, new: Path | str, output: Path | str, *, replace: Sequence[str] = (),
               only: Sequence[str] | None = None) -> Path:
    """Write ``output``: the ROIs of ``into`` (those not replaced) and those of ``new`` (those
    named ``only``, default all).

    Raises
    ------
    InputError
        ``into`` is not an RTSTRUCT, the two are on different Frames of Reference, a new
        ROI's name clashes with one of ``into`` that ``replace`` does not name, or a name in
        ``replace`` is an ROI of neither.
    """
    from rotflow_cli.io.rtstruct import _finalize, _save, read_rtstruct

    into, new, output = Path(into), Path(new), Path(output)
    read_rtstruct(into)  # an RTSTRUCT, complete (its errors are the input's)
    base = pydicom.dcmread(into)
    add = pydicom.dcmread(new)
    if only is not None:
        keep_new = {int(s.ROINumber) for s in add.StructureSetROISequence if str(s.ROIName) in set(only)}
        add.StructureSetROISequence = DicomSequence([s for s in add.StructureSetROISequence if int(s.ROINumber) in keep_new])
        for kw, key in (("ROIContourSequence", "ReferencedROINumber"), ("RTROIObservationsSequence", "ReferencedROINumber")):
            setattr(add, kw, DicomSequence([i for i in add.get(kw, []) if int(i.get(key, 0)) in keep_new]))
    fb, fa = _frame(base), _frame(add)
    if fb and fa and fb != fa:
        raise InputError(f"{into}: --into: its Frame of Reference {fb} is not that of the new ROIs ({fa})")
    replace_keys = {r.strip().lower() for r in replace}
    base_names = {str(s.ROIName).lower(): int(s.ROINumber) for s in base.StructureSetROISequence}
    new_names = [str(s.ROIName) for s in add.StructureSetROISequence]
    unknown = sorted(r for r in replace_keys if r not in base_names)
    if unknown:
        raise InputError(f"{into}: --replace: no ROI named {', '.join(map(repr, unknown))} in it")
    clash = [n for n in new_names if n.lower() in base_names and n.lower() not in replace_keys]
    if clash:
        raise InputError(
            f"{into}: --into: it already has an ROI named {', '.join(map(repr, clash))}; pass --replace NAME "
            "to put the new one in its place"
        )
    dropped = {base_names[n.lower()] for n in new_names if n.lower() in replace_keys}
    out = copy.deepcopy(base)

    def keep(seq, key):
        return [item for item in seq if int(item.get(key, 0)) not in dropped]

    ssroi = keep(out.StructureSetROISequence, "ROINumber")
    contours = keep(out.get("ROIContourSequence", []), "ReferencedROINumber")
    obs = keep(out.get("RTROIObservationsSequence", []), "ReferencedROINumber")
    used = {int(s.ROINumber) for s in ssroi}
    used_obs = {int(o.ObservationNumber) for o in obs}
    renumber: dict[int, int] = {}
    for s in add.StructureSetROISequence:
        n = int(s.ROINumber)
        if n in used:
            n = max(used | set(renumber.values()) | {0}) + 1
        renumber[int(s.ROINumber)] = n
        used.add(n)
    for s in add.StructureSetROISequence:
        item = copy.deepcopy(s)
        item.ROINumber = renumber[int(s.ROINumber)]
        if fb:
            item.ReferencedFrameOfReferenceUID = fb
        ssroi.append(item)
    for rc in add.get("ROIContourSequence", []):
        item = copy.deepcopy(rc)
        item.ReferencedROINumber = renumber[int(rc.ReferencedROINumber)]
        contours.append(item)
    for o in add.get("RTROIObservationsSequence", []):
        item = copy.deepcopy(o)
        item.ReferencedROINumber = renumber[int(o.ReferencedROINumber)]
        n = int(item.ReferencedROINumber)
        while n in used_obs:
            n += 1
        item.ObservationNumber = n
        used_obs.add(n)
        obs.append(item)
    out.StructureSetROISequence = DicomSequence(ssroi)
    out.ROIContourSequence = DicomSequence(contours)
    out.RTROIObservationsSequence = DicomSequence(obs)
    _finalize(out, for_uid=fb or fa, where=str(into),
              description=f"{base.get('StructureSetDescription', '') or into.name} + ROIs added by rotflow {__version__}")
    _save(out, output)
    return output
