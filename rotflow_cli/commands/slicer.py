"""``rotflow-slicer``: ``rotflow fill`` as a 3D Slicer CLI module (Slicer Execution Model).

Slicer (and CommonTK's readers of the same descriptions, such as ctk-cli and
slicer_cli_web) finds a module by running it with ``--xml``: it prints the module
description, an XML document that names the module, its category and its parameters.
Slicer then runs it as ``rotflow-slicer [--flag value ...] INPUT OUTPUT`` with the label
map it wrote to a temporary NRRD (or NIfTI) file and the path it wants the result at.

The run is ``rotflow fill INPUT -o OUTPUT`` with the same options, in this process, through
the same click command: the output is the one ``rotflow fill`` writes, voxel for voxel.
Slicer marks a module that writes to standard error as "completed with errors", so the
fill's summary goes to standard output when it succeeds; errors stay on standard error,
one line, with the exit codes of ``rotflow`` (docs/exit-codes.md).
"""

from __future__ import annotations

import contextlib
import io
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from rotflow_cli import __version__

__all__ = ["PARAMETERS", "description_xml", "main", "fill_arguments"]

#: The file kinds Slicer may write the input label map as (and read the output from);
#: the first is the one Slicer chooses for its temporary files.
FILE_EXTENSIONS = ".nrrd,.nii.gz,.nii,.mha"

DOCUMENTATION_URL = "https://github.com/rotflow/rotflow/blob/main/docs/slicer.md"


@dataclass(frozen=True)
class Parameter:
    """One option of ``rotflow fill`` as the module shows it.

    ``flag`` is the ``rotflow fill`` option (and the module's longflag); ``unset`` is the
    module's default that means "not given" (the option is then left out, so that
    ``rotflow fill``'s own default applies).
    """

    tag: str  # SEM element: string-enumeration, integer-enumeration, integer, string
    name: str
    flag: str
    label: str
    description: str
    default: str
    elements: tuple[str, ...] = ()
    unset: str | None = None
    minimum: int | None = None


#: The fill options a Slicer user sets, in the order the module's panel shows them.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("string-enumeration", "method", "method", "Method",
              "rotational: rotational flows; sdf: shape-based (signed distance) interpolation.",
              "rotational", ("rotational", "sdf")),
    Parameter("integer-enumeration", "order", "order", "Order",
              "3: paths through the whole drawn stack (cubic); 1: each gap from its two drawn slices alone.",
              "3", ("3", "1")),
    Parameter("integer", "every", "every", "Drawn every K-th slice",
              "The structures were drawn on every K-th slice; an empty slice of that series was drawn "
              "empty, so a structure ends there. 0: not given.",
              "0", unset="0", minimum=0),
    Parameter("string", "labels", "labels", "Labels",
              "Comma-separated label values (or names) to fill; empty: every label.",
              "", unset=""),
    Parameter("string-enumeration", "axis", "axis", "Slice axis",
              "The axis the slices were drawn across; auto: the acquisition axis.",
              "auto", ("auto", "x", "y", "z")),
)


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib: str) -> ET.Element:
    element = ET.SubElement(parent, tag, attrib)
    if text is not None:
        element.text = text
    return element


def description_xml() -> str:
    """The module description Slicer reads from ``rotflow-slicer --xml``.

    Examples
    --------
    >>> import xml.etree.ElementTree as ET
    >>> root = ET.fromstring(description_xml())
    >>> root.tag, root.findtext("category")
    ('executable', 'Segmentation')
    >>> [p.findtext("name") for p in root.iter("image")]
    ['inputVolume', 'outputVolume']
    """
    root = ET.Element("executable")
    _sub(root, "category", "Segmentation")
    _sub(root, "title", "Fill between slices (rotflow)")
    _sub(root, "description",
         "Fills the slices between drawn slices of a label map with rotational flows: each contour "
         "point of a drawn slice is carried to the next drawn slice along a circular arc, so "
         "structures that twist or move between drawn slices keep their shape. The same fill as "
         "the rotflow fill command.")
    _sub(root, "version", __version__)
    _sub(root, "documentation-url", DOCUMENTATION_URL)
    _sub(root, "license", "MIT")
    _sub(root, "contributor", "rotflow developers")
    _sub(root, "acknowledgements", "Uses SimpleITK, scikit-image, shapely, scipy and numpy.")

    io_group = _sub(root, "parameters")
    _sub(io_group, "label", "Input and output")
    _sub(io_group, "description", "The label map drawn on every few slices, and the filled one.")
    for index, (name, label, channel, text) in enumerate((
        ("inputVolume", "Drawn label map", "input", "Label map with structures drawn on some slices."),
        ("outputVolume", "Filled label map", "output", "The label map with the slices between drawn slices filled."),
    )):
        image = _sub(io_group, "image", type="label", fileExtensions=FILE_EXTENSIONS)
        _sub(image, "name", name)
        _sub(image, "label", label)
        _sub(image, "description", text)
        _sub(image, "channel", channel)
        _sub(image, "index", str(index))

    options = _sub(root, "parameters")
    _sub(options, "label", "Fill options")
    _sub(options, "description", "The options of rotflow fill (see its documentation).")
    for p in PARAMETERS:
        element = _sub(options, p.tag)
        _sub(element, "name", p.name)
        _sub(element, "longflag", p.flag)
        _sub(element, "label", p.label)
        _sub(element, "description", p.description)
        _sub(element, "default", p.default)
        for value in p.elements:
            _sub(element, "element", value)
        if p.minimum is not None:
            constraints = _sub(element, "constraints")
            _sub(constraints, "minimum", str(p.minimum))
            _sub(constraints, "step", "1")
    ET.indent(root)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def fill_arguments(argv: list[str]) -> list[str]:
    """The ``rotflow fill`` command line that a module command line ``argv`` runs.

    Options are ``--name value`` (or ``--name=value``) with the names of :data:`PARAMETERS`;
    the two positional arguments are the input and the output. A value equal to the
    parameter's ``unset`` default is left out.

    Examples
    --------
    >>> fill_arguments(["--method", "sdf", "--every", "0", "--labels", "", "in.nrrd", "out.nrrd"])
    ['fill', 'in.nrrd', '-o', 'out.nrrd', '--force', '--method', 'sdf']
    """
    by_flag = {f"--{p.flag}": p for p in PARAMETERS}
    options: list[str] = []
    positional: list[str] = []
    it = iter(argv)
    for arg in it:
        flag, eq, inline = arg.partition("=")
        if flag in by_flag:
            value = inline if eq else next(it, None)
            if value is None:
                raise _UsageError(f"{flag} needs a value")
            p = by_flag[flag]
            if p.elements and value not in p.elements:
                raise _UsageError(f"{flag} is one of {', '.join(p.elements)}, got {value!r}")
            if p.unset is None or value.strip() != p.unset:
                options += [flag, value.strip()]
        elif arg.startswith("-") and arg != "-":
            raise _UsageError(f"no such option: {arg}")
        else:
            positional.append(arg)
    if len(positional) != 2:
        raise _UsageError(f"expected INPUT and OUTPUT, got {len(positional)} argument(s)")
    # --force: Slicer names the output file itself (a temporary file it may have made).
    return ["fill", positional[0], "-o", positional[1], "--force", *options]


class _UsageError(Exception):
    pass


USAGE = "usage: rotflow-slicer [--xml] [--method M] [--order N] [--every K] [--labels L] [--axis A] INPUT OUTPUT"


def main(argv: list[str] | None = None) -> int:
    """The ``rotflow-slicer`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--xml"]:
        sys.stdout.write(description_xml())
        return 0
    if argv in (["-h"], ["--help"]):
        print(USAGE)
        print("A 3D Slicer CLI module that runs 'rotflow fill'; see docs/slicer.md.")
        return 0
    if argv == ["--version"]:
        print(f"rotflow-slicer {__version__}")
        return 0
    try:
        args = fill_arguments(argv)
    except _UsageError as exc:
        print(f"rotflow-slicer: error: {exc} ({USAGE})", file=sys.stderr)
        return 2

    import click

    from rotflow_cli.cli import main as rotflow

    print("<filter-start><filter-name>rotflow fill</filter-name>"
          "<filter-comment>filling between drawn slices</filter-comment></filter-start>", flush=True)
    messages = io.StringIO()
    with contextlib.redirect_stderr(messages):
        try:
            returned = rotflow.main(args=args, prog_name="rotflow", standalone_mode=False)
            code = returned if isinstance(returned, int) else 0  # an error's exit code, returned
        except click.ClickException as exc:  # a usage error: one line, exit 2
            exc.show()
            code = exc.exit_code
    text = messages.getvalue()
    if code == 0:
        sys.stdout.write(text)
        print("<filter-progress>1</filter-progress>\n<filter-end><filter-name>rotflow fill</filter-name>"
              "</filter-end>", flush=True)
    else:
        sys.stderr.write(text)
    return int(code)


def console() -> None:  # pragma: no cover - the console script's entry point
    sys.exit(main())
