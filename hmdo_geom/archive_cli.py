"""``hmdo export``: a reconstructed sequence as one NPZ archive and a PLY per frame (:mod:`hmdo_geom.archive`)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger("hmdo.archive")

EXPORT_EXAMPLE = ("hmdo export seq/ --session session/ --template template/ --archive seq/archive.npz "
                  "--ply seq/export/")


def register(groups: argparse._SubParsersAction) -> None:
    """Add the top-level ``export`` command."""
    from hmdo_geom.cli import add_command

    p = add_command(groups, "export", cmd_export,
                    help="a reconstructed sequence as one compact NPZ archive (meshes, poses, hand state, contact "
                         "maps; images and masks by path) and/or one PLY per frame for Blender and MeshLab",
                    example=EXPORT_EXAMPLE)
    p.add_argument("seq", type=Path, help="reconstructed sequence folder SEQ")
    p.add_argument("--archive", type=Path, help="NPZ archive to write")
    p.add_argument("--ply", type=Path, help="folder for <frame:06d>.ply: hand + object merged, contact colours")
    p.add_argument("--obj", type=Path, help="folder for <frame:06d>.obj: the same as OBJ (colours: v x y z r g b)")
    p.add_argument("--session", type=Path, help="the capture session (its image paths go into the archive)")
    p.add_argument("--masks", type=Path, help="masks folder <camera>/<frame:06d>.png (default SEQ/masks)")
    p.add_argument("--template", type=Path, help="template folder: its rest shape goes into the archive")
    p.add_argument("--pack-masks", action="store_true", help="also store the masks as bits in the archive")
    p.add_argument("--max-mm", type=float, help="top of the PLY contact colour scale, mm (default: 99th pct.)")


def cmd_export(args: argparse.Namespace) -> int:
    from hmdo_geom.archive import export_ply_sequence, read_archive, write_archive

    if args.archive is None and args.ply is None and args.obj is None:
        raise ValueError("export: give --archive FILE.npz and/or --ply DIR / --obj DIR")
    if args.archive is not None:
        if args.archive.suffix != ".npz":
            raise ValueError(f"--archive: expected a .npz path, got {args.archive}")
        meta = write_archive(args.seq, args.archive, session=args.session, masks=args.masks,
                             template=args.template, pack_masks=args.pack_masks)
        log.info("wrote %s: %d frames, hands %s", args.archive, len(meta["frames"]), meta["hands"])
    if args.ply is not None or args.obj is not None:
        source = read_archive(args.archive) if args.archive is not None else args.seq
        if not isinstance(source, dict):
            import tempfile

            with tempfile.TemporaryDirectory(prefix="hmdo_export_") as td:  # archive once for both formats
                write_archive(args.seq, Path(td) / "a.npz", template=args.template)
                source = read_archive(Path(td) / "a.npz")
        for folder, suffix in ((args.ply, ".ply"), (args.obj, ".obj")):
            if folder is not None:
                files = export_ply_sequence(source, folder, max_mm=args.max_mm, suffix=suffix)
                log.info("wrote %d %s files into %s", len(files), suffix[1:].upper(), folder)
    return 0
