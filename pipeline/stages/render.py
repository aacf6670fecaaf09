"""Render stage: photographs of every exposure into the run folder (image.exr, image.png, truth.csv,
render.json), reusing exposures whose content hash is on disk. Thin: I/O and calls."""

from __future__ import annotations

import json
from pathlib import Path

from .. import runfolder
from ..camera.exposure import case_exposures
from ..config import Config
from ..errors import ConfigError
from ..imaging.render.cache import LazyRenderer, content_hash, exposure_name, is_current, update_exposure
from ..imaging.variant import choose_variant


def main(config: Config, run_dir: Path, overwrite: bool = False, *, roi: bool | None = None,
         cases: list[str] | None = None, show_progress: bool = True) -> Path:  # fmt: skip
    """Render every exposure of a config (or of `cases`) into the run folder. Returns the folder.

    An existing run folder is reused: exposures whose content hash matches are skipped (same inputs, same
    pixels), others are rendered; `overwrite` re-renders everything.
    """
    roi = config.render.roi if roi is None else roi
    selected = [i for i, c in enumerate(config.cases) if cases is None or c.name in cases]
    if cases is not None:
        unknown = sorted(set(cases) - {c.name for c in config.cases})
        if unknown:
            raise ConfigError(
                f"--case: expected names of the config's cases ({', '.join(c.name for c in config.cases)}), "
                f"found {unknown}; fix: correct the names"
            )
    # the render stage adds to a run folder (it is the cache), so an existing folder is not an error
    run_dir = runfolder.prepare(run_dir, reuse=True)
    probed = choose_variant(config.render.variant)
    variant = probed.variant
    runfolder.write_inputs(run_dir, config)
    get_renderer = LazyRenderer(config)
    todo, done = [], {"current": 0, "rendered": 0, "sensor": 0, "truth": 0}
    for ci in selected:
        for ei, exposure in enumerate(case_exposures(config, config.cases[ci])):
            folder = run_dir / runfolder.CASES_DIR / config.cases[ci].name / exposure_name(ei)
            if overwrite or not is_current(folder, content_hash(config, ci, ei, variant, roi)):
                todo.append((ci, ei, exposure, folder))
            else:  # pixels current: at most truth.csv is rewritten (visibility code changed)
                done[update_exposure(folder, config, ci, ei, exposure, variant, roi, get_renderer)] += 1
    if done["current"] + done["truth"] and show_progress:
        print(f"render: {done['current'] + done['truth']} exposure(s) up to date ({done['truth']} with truth "
              f"rewritten), {len(todo)} to render", flush=True)  # fmt: skip
    for ci, ei, exposure, folder in todo:
        label = f"render case {config.cases[ci].name} {exposure_name(ei)}"
        with runfolder.fraction_bar(label, enabled=show_progress) as progress:
            how = update_exposure(folder, config, ci, ei, exposure, variant, roi, get_renderer, overwrite, progress)
        done[how] += 1
    choice = get_renderer.made.choice if get_renderer.made else probed
    runfolder.write_text(
        run_dir / runfolder.RENDER_JSON,
        json.dumps(
            {
                "variant": choice.variant,
                "libllvm": choice.libllvm,
                "tried": choice.tried,
                "roi": roi,
                "exposures": sum(len(config.cases[ci].stations) for ci in selected),
                "rendered": done["rendered"],
                "sensor_only": done["sensor"],
                "truth_rewritten": done["truth"],
            },
            indent=2,
        )
        + "\n",  # fmt: skip
    )
    return run_dir
