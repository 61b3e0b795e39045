"""Speed of the Blender extension, end to end in Blender (the PyPI bpy module): read the action -> new action written.

    python scripts/bench_blender.py [--backend onnx|onnx_int8] [--frames 300] [--steps 50] [--repeat 3] [--threads N]
                                    [--warm-up] [--style-preset NAME]

The content is a real 30 fps Bandai Namco walk cropped to ``--frames`` frames (its action's manual frame range),
the style another walk, both imported with Blender's own BVH importer (from ``../shared/data``, or ``--content`` /
``--style`` BVH files). Prints the first (cold: model loading included) and the best warm operator time, the warm
phases (read + retarget, inference, retarget back + write keys) and one live-guidance update.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
CONTENT_CLIP = "dataset-1_walk_sad_002"  # 411 frames at 30 fps
STYLE_CLIP = "dataset-1_walk_old_001"


def _clips(args: argparse.Namespace) -> tuple[str, str]:
    if args.content and args.style:
        return args.content, args.style
    sys.path.insert(0, str(REPO_ROOT))
    from tests.data_helpers import MISSING_DATA_REASON, extract_sample_clips

    clips = extract_sample_clips(Path(tempfile.mkdtemp()), (CONTENT_CLIP, STYLE_CLIP))
    if not clips:
        sys.exit(f"error: {MISSING_DATA_REASON}; pass --content and --style BVH files")
    return str(clips[CONTENT_CLIP]), str(clips[STYLE_CLIP])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--backend", default="onnx", choices=["auto", "onnx", "onnx_int8", "torch"])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the model's)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="inference threads (0: the runtime's default)")
    parser.add_argument("--content", help="content BVH (default: a real walk from ../shared/data)")
    parser.add_argument("--style", help="style BVH")
    parser.add_argument("--style-preset", default=None, metavar="NAME",
                        help="style by this preset of the model instead of the style action (nothing to read)")
    parser.add_argument("--warm-up", action="store_true",
                        help="warm the model as the panel does when it is first drawn, wait 3 s, then time the "
                             "first transfer (the click)")  # fmt: skip
    args = parser.parse_args()
    content, style = _clips(args)

    sys.path.insert(0, str(REPO_ROOT))
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="addon")
    bpy.context.preferences.addons["addon"].preferences.threads = args.threads
    from addon import job as transfer_job
    from addon import live
    from addon.operators import settings_request

    for path, name in ((content, "content"), (style, "style")):
        bpy.ops.import_anim.bvh(filepath=path, global_scale=0.01, update_scene_fps=True, update_scene_duration=True)
        bpy.context.object.name = name
        bpy.context.object.animation_data.action.name = name
    action = bpy.data.actions["content"]
    action.use_frame_range = True
    action.frame_start, action.frame_end = 1, args.frames
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base
    settings = scene.mcm_ldm
    settings.content_object = bpy.data.objects["content"]
    settings.content_action = action
    settings.style_action = bpy.data.actions["style"]
    if args.style_preset:
        settings.style_source, settings.style_preset = "PRESET", args.style_preset
    settings.backend = args.backend
    if args.steps is not None:
        settings.steps = args.steps

    if args.warm_up:  # the panel's first draw warms the model off the main thread and detects the content's
        # mapping for its mapping box; the click comes 3 s later
        from addon import engine, panel

        thread = engine.warm_up_in_background(settings_request(bpy.context).model_dir,
                                              settings_request(bpy.context).options)  # fmt: skip
        panel.mapping_summary(bpy.context, settings.content_object)
        time.sleep(3.0)
        if thread is not None:
            thread.join()
    times = []
    for k in range(args.repeat + 1):
        settings.output_name = f"result_{k}"
        begin = time.perf_counter()
        bpy.ops.mcm_ldm.transfer_style()
        times.append(time.perf_counter() - begin)
    request = settings_request(bpy.context)
    begin = time.perf_counter()
    job = transfer_job.read_job(bpy.context, request)
    read_s = time.perf_counter() - begin
    result = transfer_job.compute(job)
    infer_s = time.perf_counter() - begin - read_s
    transfer_job.write_result(job, result)
    write_s = time.perf_counter() - begin - read_s - infer_s
    live.remember(scene.name, job, job.output_name)
    live_s = min(live.apply(scene.name, g, settings.strength, settings.detail) for g in (3.0, 3.5, 4.0))

    runtime = job.session.backend
    backend = f"{type(runtime).__name__} {runtime.precision}, {getattr(runtime, 'threads', '?')} inference threads"
    print(f"Blender {bpy.app.version_string}, {backend}, {os.cpu_count()} CPUs, {args.frames} frames at {fps:g} fps "
          f"({args.frames / fps:.1f} s), {request.options.steps} steps, guidance {request.options.guidance}, "
          f"strength {request.options.strength}")  # fmt: skip
    first = "after the panel's warm-up" if args.warm_up else "model loading included"
    print(f"transfer_style end to end: first call {times[0]:.2f} s ({first}), "
          f"warm best {min(times[1:]):.2f} s over {args.repeat}")  # fmt: skip
    print(f"warm phases: read + retarget {read_s:.2f} s, inference {infer_s:.2f} s "
          f"(prepare {result.seconds['prepare']:.2f}, denoise {result.seconds['denoise']:.2f}, "
          f"decode {result.seconds['decode']:.2f}), retarget back + write {write_s:.2f} s")  # fmt: skip
    print(f"live guidance update (denoise + rewrite keys in place): best {live_s:.2f} s")
    sys.stdout.flush()
    os._exit(0)  # the PyPI bpy 4.5 can hang at interpreter exit


if __name__ == "__main__":
    main()
