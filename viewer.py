"""A top-down view of the race (§4.2; Figure 4's colours), as a layer on TorcsEnv.

``TopDownView`` is a gymnasium wrapper: it leaves the environment as it is and draws what the
environment exposes publicly, the track (``env.unwrapped.track``), our car (``info["pose"]``),
the opponents (``info["opponent_poses"]`` in compete mode) and our rangefinders
(``info["track"]`` at ``env.unwrapped.angles_deg``, SCR's clockwise degrees).

    env = TopDownView(TorcsEnv(mode="compete"), render_mode="rgb_array", size=600)
    obs, info = env.reset(seed=0)
    frame = env.render()               # (600, 600, 3) uint8, north up

With render_mode="human" every reset and step shows the frame in a matplotlib window.

    python viewer.py RUN_DIR [--out FILE]    # the run's recorded race (eval_race.npz) as a GIF

writes race.gif where plot.py writes the run's figures (RUN_DIR if under runs/, else
runs/plots/<its name>/).
"""
import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from PIL import Image, ImageDraw

import plot
from torcs_env import CAR_LENGTH, TorcsEnv, load_track


class TopDownView(gym.Wrapper):
    """Top-down RGB frames (PIL), north up: the track (a quad per piece between its edges), the
    cars (ours blue, the others orange, as in Figure 4; at least MIN_CAR_PX long, to be seen)
    and our rays to where they meet the edges."""

    RENDER_MODES = ("rgb_array", "human")
    GRASS, TARMAC, EDGE = (58, 110, 52), (96, 96, 100), (235, 235, 235)
    CAR, OTHER_CAR, RAY = (30, 90, 220), (245, 130, 30), (250, 200, 40)
    MIN_CAR_PX = 10.0
    MARGIN = 0.04             # of the track's larger extent, grass round it on each side

    def __init__(self, env, render_mode="rgb_array", size=600):
        super().__init__(env)
        if render_mode not in self.RENDER_MODES:
            raise ValueError(f"render_mode must be one of {self.RENDER_MODES}, "
                             f"got {render_mode!r}")
        if not (isinstance(size, (int, np.integer)) and size > 0):
            raise ValueError(f"size must be a positive number of pixels, got {size!r}")
        self._mode, self.size = render_mode, int(size)
        self.metadata = {**env.metadata, "render_modes": list(self.RENDER_MODES)}
        self._info, self._figure = None, None
        track = env.unwrapped.track
        edges = np.concatenate((track.left, track.right))
        span = float((edges.max(axis=0) - edges.min(axis=0)).max())
        self._origin = edges.min(axis=0) - self.MARGIN * span
        self._scale = self.size / ((1.0 + 2.0 * self.MARGIN) * span)      # pixels per metre
        self._background = Image.new("RGB", (self.size, self.size), self.GRASS)
        draw, width = ImageDraw.Draw(self._background), max(1, round(0.3 * self._scale))
        n = len(track.s)
        for i, j in zip(range(n), np.roll(np.arange(n), -1)):      # the last piece closes
            draw.polygon(self._px([track.left[i], track.left[j], track.right[j],
                                   track.right[i]]), fill=self.TARMAC)
            for edge in (track.left, track.right):
                draw.line(self._px([edge[i], edge[j]]), fill=self.EDGE, width=width)

    @property
    def render_mode(self):
        return self._mode

    def reset(self, *, seed=None, options=None):
        obs, self._info = self.env.reset(seed=seed, options=options)
        if self._mode == "human":
            self.render()
        return obs, self._info

    def step(self, action):
        obs, reward, terminated, truncated, self._info = self.env.step(action)
        if self._mode == "human":
            self.render()
        return obs, reward, terminated, truncated, self._info

    def render(self):
        """The frame of the last reset or step ("rgb_array"), or shown in a window ("human")."""
        if self._info is None:
            raise RuntimeError("call reset() before render()")
        frame = self.draw(self._info)
        if self._mode == "rgb_array":
            return frame
        import matplotlib.pyplot as plt      # only needed to show
        if self._figure is None:
            self._figure, ax = plt.subplots()
            self._shown = ax.imshow(frame)
            ax.set_axis_off()
        self._shown.set_data(frame)
        plt.pause(0.001)
        return None

    def close(self):
        if self._figure is not None:
            import matplotlib.pyplot as plt
            plt.close(self._figure)
            self._figure = None
        super().close()

    def _px(self, points):
        """World points (m) -> pixel (column, row), y up."""
        q = ((np.reshape(points, (-1, 2)) - self._origin) * self._scale).tolist()
        return [(u, self.size - v) for u, v in q]

    def draw(self, info):
        """An (size, size, 3) uint8 frame of a step's ``info``."""
        poses = [info["pose"], *info.get("opponent_poses", ())]      # CGs (x, y, yaw), ours first
        x, y, yaw = poses[0]
        ranges = np.asarray(info["track"])
        img = self._background.copy()
        draw = ImageDraw.Draw(img)
        if ranges[0] >= 0:                                   # off the track they read -1
            rays = yaw - np.radians(self.env.unwrapped.angles_deg)     # SCR's run clockwise
            ends = np.column_stack((x + ranges * np.cos(rays), y + ranges * np.sin(rays)))
            for end in self._px(ends):
                draw.line(self._px([x, y]) + [end], fill=self.RAY, width=1)
        grow = max(1.0, self.MIN_CAR_PX / (CAR_LENGTH * self._scale))
        for k in reversed(range(len(poses))):                # ours last: on top
            draw.polygon(self._px(plot.car_corners(poses[k][2]) * grow + np.asarray(poses[k][:2])),
                         fill=self.CAR if k == 0 else self.OTHER_CAR)
        return np.asarray(img, dtype=np.uint8)


def race_gif(track, race, out, every=5, size=500):
    """A recorded race (eval_race.npz: our pose and the opponents'), every `every`-th step, as
    an animated GIF of top-down frames (no rays: the recording has no rangefinders)."""
    view = TopDownView(TorcsEnv(track=track), size=size)
    no_rays = np.full(19, -1.0)
    frames = [Image.fromarray(view.draw({"pose": p, "opponent_poses": o, "track": no_rays}))
              for p, o in zip(race["pose"][::every], race["opponent_poses"][::every])]
    # one palette for every frame, no dithering: quantizing each frame anew is slow and big
    first = frames[0].quantize(64)
    frames = [first] + [f.quantize(palette=first, dither=Image.Dither.NONE) for f in frames[1:]]
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=100, loop=0)


def main(argv=None):
    p = argparse.ArgumentParser(description="A run's recorded race as an animated GIF.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, metavar="FILE", help="default: race.gif beside plot.py's")
    a = p.parse_args(argv)
    if not (a.run_dir / "eval_race.npz").is_file():
        p.error(f"{a.run_dir}: no eval_race.npz (a finished train.py run, or an --eval in "
                "compete mode)")
    cfg = json.loads((a.run_dir / "config.json").read_text())
    out = a.out or plot.output_dir(a.run_dir) / "race.gif"
    out.parent.mkdir(parents=True, exist_ok=True)
    race_gif(load_track(cfg["track"]), dict(np.load(a.run_dir / "eval_race.npz")), out,
             every=max(1, round(1.0 / cfg["control_dt"])))
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
