"""mkdocs hook: the figures under results/ and agents/designs/ join the site at the same paths.

mkdocs serves only files under docs/; the pages link the figures as ``../results/NAME.png`` (the
path that also works when the page is read on its own), and this hook registers each PNG under
that source path with ``results/NAME.png`` as its place in the built site.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File, InclusionLevel

FIGURES = ("results/*.png", "agents/designs/*.png")


def on_files(files, config):
    root = Path(config.config_file_path).parent
    for pattern in FIGURES:
        for path in sorted(root.glob(pattern)):
            rel = path.relative_to(root).as_posix()
            figure = File.generated(config, f"../{rel}", abs_src_path=str(path), inclusion=InclusionLevel.INCLUDED)
            figure.dest_uri = rel
            files.append(figure)
    return files
