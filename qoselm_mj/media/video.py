"""Writing frames to MP4 (H.264, yuv420p: plays in browsers) or GIF, atomically.

Both go through the ffmpeg that imageio-ffmpeg bundles.  Frames are streamed to ffmpeg
through a pipe, so encoding runs in its own process beside the renderer.  The output is
written to a temporary file next to the destination and renamed only when ffmpeg has
finished, so an error or an interrupt never leaves a half-written video behind.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fileio import OutputError, atomic_path

VIDEO_FORMATS = (".mp4", ".gif")


class VideoError(OutputError):
    """Encoding failed (one-line message naming the file)."""


def _writer(path: str, size: tuple[int, int], fps: float, fmt: str):
    import imageio_ffmpeg

    if fmt == ".gif":
        # One pass: ffmpeg keeps the frames, builds one palette for the whole clip.
        params = ["-filter_complex",
                  "split[a][b];[a]palettegen=max_colors=128:stats_mode=full[p];"
                  "[b][p]paletteuse=dither=none", "-loop", "0"]
        gen = imageio_ffmpeg.write_frames(path, size, fps=fps, codec="gif", quality=None,
                                          pix_fmt_out="pal8", macro_block_size=1,
                                          ffmpeg_log_level="error", output_params=params)
    else:
        params = ["-preset", "veryfast", "-crf", "23", "-movflags", "+faststart"]
        gen = imageio_ffmpeg.write_frames(path, size, fps=fps, codec="libx264", quality=None,
                                          pix_fmt_out="yuv420p", macro_block_size=16,
                                          ffmpeg_log_level="error", output_params=params)
    gen.send(None)
    return gen


def write_video(path, frames, fps: float) -> int:
    """Encode an iterable of (H, W, 3) uint8 frames to `path` (.mp4 or .gif); returns
    the number of frames.  Nothing is left at `path` unless it all worked."""
    p = Path(path)
    fmt = p.suffix.lower()
    if fmt not in VIDEO_FORMATS:
        raise OutputError(f"{p}: a video must end in .mp4 or .gif")
    if not (fps > 0 and np.isfinite(fps)):
        raise ValueError(f"fps must be positive, got {fps!r}")
    n = 0
    with atomic_path(p) as tmp:
        gen = None
        try:
            for frame in frames:
                frame = np.ascontiguousarray(frame, dtype=np.uint8)
                if gen is None:
                    h, w = frame.shape[:2]
                    gen = _writer(tmp, (w, h), float(fps), fmt)
                gen.send(frame)
                n += 1
            if gen is None:
                raise VideoError(f"{p}: no frames to write")
            try:
                gen.close()  # waits for ffmpeg; raises if it failed
            except Exception as e:
                raise VideoError(f"{p}: ffmpeg failed: {' '.join(str(e).split())}") from None
            gen = None
        finally:
            if gen is not None:  # an error while feeding frames: stop ffmpeg, then unlink
                try:
                    gen.close()
                except Exception:
                    pass
    return n


def probe(path) -> dict:
    """Frame count, size, fps and codec of a video, read back by decoding it all."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = reader.__next__()
    n = 0
    for _ in reader:
        n += 1
    return {"frames": n, "size": tuple(meta["size"]), "fps": meta["fps"],
            "codec": meta.get("codec"), "pix_fmt": meta.get("pix_fmt")}
