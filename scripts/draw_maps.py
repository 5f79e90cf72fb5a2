"""Draw the stand-in source images of the shipped maps and run the gridmap pipeline on them.

The agencies' maps that the thesis used (the Etna monitoring area, thesis Fig. 4.3; the Swiss
avalanche map, Fig. 5.30) are not available, so the project draws its own stand-ins: a synthetic
terrain with the real places at their approximate coordinates, an area of interest in one colour
on a background of other colours (terrain, contours, forest, labels, noise) so that the HSV
thresholds matter, and markers of the features that set the interest. Then it runs
:func:`etnapatrol.problem.gridmap.make_map` with the parameters below, which writes ``maps/<name>/``.

The drawing is deterministic (fixed seeds, matplotlib Agg). The committed ``source.png`` is the
reference: the tests re-run the pipeline on it, not this script.

    python scripts/draw_maps.py            # both maps into maps/
    python scripts/draw_maps.py --only etna --out /tmp/maps
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.patheffects as pe  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402

from etnapatrol.problem.gridmap import InterestClass, InterestFeature, make_map  # noqa: E402
from etnapatrol.problem.maps import latlon_to_metres, metres_to_latlon  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
METRES_PER_PIXEL = 10.0
MARGIN = {"left": 60, "top": 78, "right": 262, "bottom": 56}
HALO = [pe.withStroke(linewidth=2.6, foreground="white")]


# --------------------------------------------------------------------------------------------
# Drawing helpers
# --------------------------------------------------------------------------------------------


def smooth_noise(shape, scale_px, seed):
    """Smooth random field in about -1..1: white noise blurred at scale_px, normalised."""
    rng = np.random.default_rng(seed)
    field = cv2.GaussianBlur(rng.standard_normal(shape).astype(np.float32), (0, 0), scale_px)
    return field / (np.abs(field).max() + 1e-9)


def hillshade(z, mpp, azimuth_deg=315.0, altitude_deg=45.0):
    """Lambertian hillshade in 0..1 of an elevation array (rows grow southwards)."""
    dz_dy, dz_dx = np.gradient(z, mpp)
    slope = np.arctan(np.hypot(dz_dx, dz_dy))
    aspect = np.arctan2(-dz_dx, dz_dy)
    az, alt = np.radians(azimuth_deg), np.radians(altitude_deg)
    shade = np.sin(alt) * np.cos(slope) + np.cos(alt) * np.sin(slope) * np.cos(az - aspect)
    return np.clip(shade, 0, 1)


def colour_ramp(values, stops):
    """Interpolate RGB colours (0..1) over value stops: stops = [(value, (r, g, b)), ...]."""
    xs = np.array([s[0] for s in stops], dtype=float)
    cols = np.array([s[1] for s in stops], dtype=float) / 255.0
    return np.stack([np.interp(values, xs, cols[:, k]) for k in range(3)], axis=-1)


def smooth_polygon(points, seed, wobble_m=110.0, iterations=3, step_m=250.0):
    """Subdivide a polygon (metres), jitter its vertices, and round it with Chaikin's scheme."""
    rng = np.random.default_rng(seed)
    pts = np.asarray(points, dtype=float)
    dense = []
    for a, b in zip(pts, np.roll(pts, -1, axis=0)):
        n = max(1, int(np.hypot(*(b - a)) // step_m))
        for t in np.arange(n) / n:
            dense.append(a + t * (b - a))
    dense = np.array(dense) + rng.normal(0, wobble_m, (len(dense), 2))
    for _ in range(iterations):
        nxt = np.roll(dense, -1, axis=0)
        dense = np.stack([0.75 * dense + 0.25 * nxt, 0.25 * dense + 0.75 * nxt], axis=1).reshape(-1, 2)
    return dense


class Canvas:
    """A figure whose data coordinates are image pixels, with the map frame at MARGIN."""

    def __init__(self, frame_w_px, frame_h_px):
        self.fw, self.fh = frame_w_px, frame_h_px
        self.w = MARGIN["left"] + frame_w_px + MARGIN["right"]
        self.h = MARGIN["top"] + frame_h_px + MARGIN["bottom"]
        self.fig = plt.figure(figsize=(self.w / 100, self.h / 100), dpi=100)
        self.ax = self.fig.add_axes((0, 0, 1, 1))
        self.ax.set_xlim(0, self.w)
        self.ax.set_ylim(self.h, 0)
        self.ax.axis("off")
        self.ax.add_patch(Rectangle((0, 0), self.w, self.h, color="white", zorder=-10))

    @property
    def roi(self):
        x0, y0 = MARGIN["left"], MARGIN["top"]
        return (x0, y0, x0 + self.fw, y0 + self.fh)

    def px(self, xy_m):
        """Frame metres (east, south) -> image pixel coordinates."""
        xy = np.asarray(xy_m, dtype=float) / METRES_PER_PIXEL
        return xy + np.array([MARGIN["left"], MARGIN["top"]])

    def clip(self, artist):
        """Clip an artist to the map frame."""
        x0, y0, x1, y1 = self.roi
        box = Rectangle((x0, y0), x1 - x0, y1 - y0, transform=self.ax.transData)
        for a in artist if isinstance(artist, list) else [artist]:
            a.set_clip_path(box)
        return artist

    def raster(self, rgb, zorder=0):
        x0, y0, x1, y1 = self.roi
        self.ax.imshow(rgb, extent=(x0, x1, y1, y0), interpolation="nearest", zorder=zorder)

    def to_array(self, noise_seed):
        """Render to a BGR uint8 array with scanner-like salt-and-pepper noise on the map frame."""
        self.fig.canvas.draw()
        rgba = np.asarray(self.fig.canvas.buffer_rgba())
        plt.close(self.fig)
        rgb = rgba[..., :3].astype(np.float32)
        rng = np.random.default_rng(noise_seed)
        x0, y0, x1, y1 = self.roi
        frame = rgb[y0:y1, x0:x1]
        salt = rng.random(frame.shape[:2])
        frame[salt < 0.001] = 20.0
        frame[salt > 0.999] = 245.0
        return cv2.cvtColor(np.clip(rgb, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR)

    def frame_decorations(self, anchor, title, subtitle, graticule_deg):
        """Frame border, graticule ticks, title, scale bar and north arrow."""
        ax = self.ax
        x0, y0, x1, y1 = self.roi
        ax.add_patch(Rectangle((x0 - 1.5, y0 - 1.5), self.fw + 3, self.fh + 3, fill=False, lw=1.6,
                               edgecolor="black", zorder=20))
        ax.text(x0, 30, title, fontsize=15, fontweight="bold", va="center", ha="left")
        ax.text(x0, 56, subtitle, fontsize=8.5, va="center", ha="left", color="#333333")
        lat0, lon0 = anchor
        lat1, lon1 = metres_to_latlon(lat0, lon0, self.fw * METRES_PER_PIXEL, self.fh * METRES_PER_PIXEL)
        for lat in np.arange(np.ceil(lat1 / graticule_deg) * graticule_deg, lat0, graticule_deg):
            _, south = latlon_to_metres(lat0, lon0, lat, lon0)
            y = y0 + south / METRES_PER_PIXEL
            ax.plot([x0, x1], [y, y], color="#666666", lw=0.5, ls=(0, (4, 4)), alpha=0.7, zorder=6)
            ax.text(x0 - 5, y, f"{lat:.2f}°N", fontsize=7, ha="right", va="center", rotation=90)
        for lon in np.arange(np.ceil(lon0 / graticule_deg) * graticule_deg, lon1, graticule_deg):
            east, _ = latlon_to_metres(lat0, lon0, lat0, lon)
            x = x0 + east / METRES_PER_PIXEL
            ax.plot([x, x], [y0, y1], color="#666666", lw=0.5, ls=(0, (4, 4)), alpha=0.7, zorder=6)
            ax.text(x, y1 + 12, f"{lon:.2f}°E", fontsize=7, ha="center", va="center")
        # scale bar: 2 km, in the bottom margin
        bx, by = x1 - 200, y1 + 32
        for k in range(4):
            ax.add_patch(Rectangle((bx + k * 50, by), 50, 7, facecolor="black" if k % 2 == 0 else "white",
                                   edgecolor="black", lw=0.8, zorder=20))
        for k, label in ((0, "0"), (2, "1"), (4, "2 km")):
            ax.text(bx + k * 50, by - 6, label, fontsize=7, ha="center")
        # north arrow, in the right panel
        nx, ny = x1 + 40, y0 + 40
        ax.annotate("", xy=(nx, ny - 22), xytext=(nx, ny + 18),
                    arrowprops=dict(arrowstyle="-|>", color="black", lw=1.4), zorder=20)
        ax.text(nx, ny - 30, "N", fontsize=11, fontweight="bold", ha="center", va="bottom")

    def legend(self, entries, y_start, heading):
        """Legend entries in the right panel: (kind, colour, text) with kind patch | line | marker."""
        ax = self.ax
        x = self.roi[2] + 22
        ax.text(x, y_start, heading, fontsize=10, fontweight="bold", va="center")
        y = y_start + 26
        for kind, colour, text, *extra in entries:
            if kind == "patch":
                ax.add_patch(Rectangle((x, y - 7), 26, 14, facecolor=colour, edgecolor="#222222", lw=0.6,
                                       alpha=extra[0] if extra else 1.0))
            elif kind == "line":
                ax.plot([x, x + 26], [y, y], color=colour, lw=extra[0] if extra else 2.5)
            else:
                ax.plot([x + 13], [y], marker=kind, color=colour, markersize=9, markeredgecolor="#222222",
                        markeredgewidth=0.5, linestyle="none")
            ax.text(x + 34, y, text, fontsize=7.8, va="center")
            y += 24
        return y


def label(ax, xy_px, text, **kw):
    kw.setdefault("fontsize", 7.5)
    ax.text(*xy_px, text, path_effects=HALO, zorder=30, **kw)


def place_xy(anchor, lat, lon):
    return np.array(latlon_to_metres(anchor[0], anchor[1], lat, lon))


# --------------------------------------------------------------------------------------------
# Mount Etna (thesis 4.1.1, Fig. 4.3 stand-in)
# --------------------------------------------------------------------------------------------

ETNA_ANCHOR = (37.7800, 14.9550)  # NW corner of the map frame, WGS84
ETNA_FRAME_M = (7400.0, 7900.0)   # eq. 4.1 with 500 m cells: ceil(14.8) = 15 columns, ceil(15.8) = 16 rows

ETNA_CRATERS = [  # approximate positions of the summit craters
    ("Voragine", 37.7510, 14.9934),
    ("Bocca Nuova", 37.7502, 14.9903),
    ("North-East Crater", 37.7547, 14.9966),
    ("South-East Crater", 37.7466, 15.0013),
]
ETNA_INFRASTRUCTURE = [  # (name, lat, lon, kind, marker)
    ("Osservatorio Pizzi Deneri (INGV)", 37.7663, 15.0175, "observatory", "*"),
    ("Torre del Filosofo", 37.7330, 14.9960, "refuge", "s"),
    ("Funivia dell'Etna, upper station", 37.7168, 14.9985, "cable car", "s"),
    ("Rifugio della Montagnola", 37.7205, 15.0070, "refuge", "s"),
]
# Jeep tracks as (lat, lon) polylines: south track from the cable car to Torre del Filosofo and the
# south-east crater; north track from Piano Provenzana (off the frame) to the observatory.
ETNA_TRACKS = [
    [(37.7089, 14.9975), (37.7168, 14.9985), (37.7205, 15.0040), (37.7262, 14.9990), (37.7330, 14.9960),
     (37.7400, 15.0000), (37.7440, 15.0025)],
    [(37.7800, 15.0270), (37.7735, 15.0250), (37.7700, 15.0195), (37.7663, 15.0175), (37.7590, 15.0060),
     (37.7560, 14.9990)],
]
# The monitoring area, frame metres (east, south), before smoothing: concavities at the Valle del
# Bove (east), a western and a northern notch.
ETNA_AREA = [
    (500, 500), (1700, 200), (2200, 1200), (3000, 1350), (3350, 250), (4700, 100), (6100, 300),
    (7050, 1200), (7250, 2500), (6900, 3400), (5450, 3700), (5050, 4500), (5300, 5450), (6400, 5650),
    (7050, 6600), (6400, 7650), (4800, 7800), (3700, 7550), (2500, 7800), (1200, 7650), (400, 6800),
    (150, 5500), (650, 4500), (1650, 3750), (1300, 3050), (200, 2850), (100, 1600),
]

ETNA_AREA_RGB = (255, 92, 24)
ETNA_EDGE_RGB = (185, 20, 20)
ETNA_CRATER_RGB = (150, 0, 170)
ETNA_INFRA_RGB = (0, 70, 235)

ETNA_INTEREST_FORMULA = (
    "score = max(1.0 * exp(-d_crater / 1200 m), 0.7 * exp(-d_infrastructure / 1000 m)), "
    "d = distance in metres from the cell centre to the nearest pixel of the magenta crater markers "
    "or of the blue infrastructure markers (refuges, observatory, cable car, jeep tracks); "
    "R_abs0 = (64, 128, 191, 255)[min(floor(4 * score), 3)] on flyable cells, 0 outside"
)


def draw_etna(path: Path) -> dict:
    """Draw maps/etna/source.png and return the make_map parameters."""
    fw, fh = int(ETNA_FRAME_M[0] / METRES_PER_PIXEL), int(ETNA_FRAME_M[1] / METRES_PER_PIXEL)
    cv = Canvas(fw, fh)
    ax = cv.ax
    ys, xs = (np.mgrid[0:fh, 0:fw] + 0.5) * METRES_PER_PIXEL
    summit = place_xy(ETNA_ANCHOR, 37.7510, 14.9934)
    r = np.hypot(xs - summit[0], ys - summit[1])
    z = 3330 - 0.25 * r + 55 * smooth_noise((fh, fw), 25, 1) + 25 * smooth_noise((fh, fw), 6, 2)
    z -= 90 * np.exp(-(r / 260) ** 2)  # summit crater depression
    # Valle del Bove: an elliptical depression with steep walls, east of the summit
    vb = np.hypot((xs - 7300) / 1900, (ys - 4700) / 1350)
    z -= 650 / (1 + np.exp((vb - 1.0) / 0.05))
    for cx, cy, height, radius in ((3900, 6750, 120, 230), (1200, 5200, 90, 200), (5900, 1000, 80, 180),
                                   (2300, 2300, 70, 170), (6300, 6900, 70, 200)):
        z += height * np.exp(-(np.hypot(xs - cx, ys - cy) / radius) ** 2)  # flank cinder cones
    shade = hillshade(z, METRES_PER_PIXEL)
    base = colour_ramp(z, [(1700, (206, 196, 170)), (2300, (186, 178, 162)), (2800, (168, 162, 156)),
                           (3300, (150, 146, 146))])
    # recent lava flows: darker tongues radiating from the summit (noise stretched along the radius)
    polar = np.pad(np.random.default_rng(3).standard_normal((720, 600)).astype(np.float32), ((60, 60), (0, 0)),
                   mode="wrap")
    polar = cv2.GaussianBlur(polar, (0, 0), sigmaX=40, sigmaY=3)[60:-60]
    polar /= np.abs(polar).max()
    theta = np.arctan2(ys - summit[1], xs - summit[0]) + 0.5 * smooth_noise((fh, fw), 70, 4)  # meanders
    theta_idx = ((theta + np.pi) / (2 * np.pi) * 720).astype(int) % 720
    flows = polar[theta_idx, np.minimum((r / 20).astype(int), 599)]
    lava = (flows > 0.42) & (r > 450) & (z < 3150)
    base[lava] = base[lava] * 0.62
    rgb = np.clip(base * (0.62 + 0.5 * shade[..., None]), 0, 1)
    cv.raster(rgb, zorder=0)

    gx, gy = cv.px(np.stack([xs[0], np.zeros(fw)], 1))[:, 0], cv.px(np.stack([np.zeros(fh), ys[:, 0]], 1))[:, 1]
    levels = np.arange(1500, 3400, 100)
    ax.contour(gx, gy, z, levels=levels[levels % 500 != 0], colors=["#96603a"], linewidths=0.55, zorder=2)
    index = ax.contour(gx, gy, z, levels=levels[levels % 500 == 0], colors=["#7a4a2a"], linewidths=1.1, zorder=2)
    ax.clabel(index, fmt="%d", fontsize=6.5, inline=True, inline_spacing=2)

    area = cv.px(smooth_polygon(ETNA_AREA, seed=7))
    cv.clip(ax.add_patch(Polygon(area, closed=True, facecolor=np.array(ETNA_AREA_RGB) / 255, alpha=0.62,
                                 edgecolor="none", zorder=4)))
    cv.clip(ax.add_patch(Polygon(area, closed=True, fill=False, edgecolor=np.array(ETNA_EDGE_RGB) / 255,
                                 lw=2.2, zorder=5)))
    cv.frame_decorations(ETNA_ANCHOR, "Mount Etna \u2014 summit monitoring area",
                         "Stand-in drawing for etnapatrol (not an official map): terrain is synthetic, "
                         "places at approximate positions. WGS84.", 0.01)

    infra = np.array(ETNA_INFRA_RGB) / 255
    for track in ETNA_TRACKS:
        pts = cv.px([place_xy(ETNA_ANCHOR, la, lo) for la, lo in track])
        cv.clip(ax.plot(pts[:, 0], pts[:, 1], color=infra, lw=3.2, solid_capstyle="round", zorder=8))
    crater_c = np.array(ETNA_CRATER_RGB) / 255
    for name, la, lo in ETNA_CRATERS:
        x, y = cv.px(place_xy(ETNA_ANCHOR, la, lo))
        ax.plot([x], [y], marker="^", markersize=12, color=crater_c, markeredgecolor="black",
                markeredgewidth=0.6, zorder=9)
    for name, la, lo, kind, marker in ETNA_INFRASTRUCTURE:
        x, y = cv.px(place_xy(ETNA_ANCHOR, la, lo))
        ax.plot([x], [y], marker=marker, markersize=14 if marker == "*" else 10, color=infra,
                markeredgecolor="black", markeredgewidth=0.6, zorder=9)
    # labels, placed off the markers
    offsets = {"Voragine": (-12, -10, "right"), "Bocca Nuova": (-12, 10, "right"),
               "North-East Crater": (10, -10, "left"), "South-East Crater": (12, 6, "left"),
               "Osservatorio Pizzi Deneri (INGV)": (-12, 18, "center"), "Torre del Filosofo": (12, 0, "left"),
               "Funivia dell'Etna, upper station": (-12, 0, "right"), "Rifugio della Montagnola": (12, 2, "left")}
    for name, la, lo, *_ in ETNA_CRATERS + ETNA_INFRASTRUCTURE:
        x, y = cv.px(place_xy(ETNA_ANCHOR, la, lo))
        dx, dy, ha = offsets[name]
        label(ax, (x + dx, y + dy), name, ha=ha, va="center")
    x, y = cv.px((6600, 4750))
    label(ax, (x, y), "Valle\ndel Bove", fontsize=9, style="italic", ha="center", va="center", color="#4a3a30")
    x, y = cv.px((4300, 7880))
    ax.text(x, y + 22, "\u2193 Rifugio Sapienza (1.0 km)", fontsize=7, ha="center", va="center")

    y = cv.legend([("patch", np.array(ETNA_AREA_RGB) / 255, "monitoring area", 0.62),
                   ("line", np.array(ETNA_EDGE_RGB) / 255, "area boundary"),
                   ("^", crater_c, "summit crater"),
                   ("s", infra, "refuge, cable car"),
                   ("*", infra, "observatory"),
                   ("line", infra, "jeep track", 3.2),
                   ("line", "#96603a", "contour, 100 m", 0.8),
                   ("patch", "#6e6a66", "recent lava flow")],
                  cv.roi[1] + 100, "Legend")
    ax.text(cv.roi[2] + 22, y + 20, "Interest R_abs0 is higher\nnear the craters and near\n"
            "infrastructure (see\nmetadata.json).\n\nDrawn by\nscripts/draw_maps.py", fontsize=7.5, va="top")
    image = cv.to_array(noise_seed=11)
    cv2.imwrite(str(path), image)

    places = ([{"name": n, "lat": la, "lon": lo, "kind": "crater"} for n, la, lo in ETNA_CRATERS]
              + [{"name": n, "lat": la, "lon": lo, "kind": k} for n, la, lo, k, _ in ETNA_INFRASTRUCTURE])
    return dict(
        cell_size_m=500.0, map_width_m=ETNA_FRAME_M[0], map_height_m=ETNA_FRAME_M[1], roi=cv.roi,
        hsv_ranges=[((0, 110, 165), (14, 255, 255))],
        median_ksize=5, fill_threshold=0.5,
        interest_features=[
            InterestFeature("summit craters", [((140, 150, 80), (160, 255, 255))], weight=1.0, length_m=1200.0),
            InterestFeature("infrastructure", [((105, 150, 120), (120, 255, 255))], weight=0.7, length_m=1000.0),
        ],
        takeoff="Funivia dell'Etna, upper station",
        anchor=ETNA_ANCHOR, places=places, name="etna",
        extra_metadata={
            "title": "Mount Etna summit monitoring area",
            "interest_formula": ETNA_INTEREST_FORMULA,
            "provenance": (
                "Stand-in for the monitoring-area map of the public safety agencies used in the thesis "
                "(thesis 4.1.1, Fig. 4.3), which is not available. source.png is drawn by "
                "scripts/draw_maps.py: synthetic terrain, an area of interest drawn by hand around the "
                "summit craters (near 37.75 N, 14.99 E) with concavities at the Valle del Bove and two "
                "notches, craters and infrastructure at approximate positions. Not an official map."),
        },
    )


# --------------------------------------------------------------------------------------------
# Swiss Alps, Davos (thesis 5.5, Fig. 5.30 stand-in)
# --------------------------------------------------------------------------------------------

ALPS_ANCHOR = (46.8400, 9.7700)
ALPS_FRAME_M = (7800.0, 7300.0)  # 500 m cells: ceil(15.6) = 16 columns, ceil(14.6) = 15 rows

# European avalanche danger scale colours (levels 1 to 4) and the connector corridor colour.
ALPS_DANGER = [
    ("danger 1 (low)", (204, 255, 102), 64, [((34, 90, 190), (46, 255, 255))]),
    ("danger 2 (moderate)", (255, 255, 0), 128, [((25, 120, 190), (33, 255, 255))]),
    ("danger 3 (considerable)", (255, 153, 0), 191, [((12, 140, 190), (22, 255, 255))]),
    ("danger 4 (high)", (255, 0, 0), 255, [((0, 140, 170), (7, 255, 255)), ((172, 140, 170), (179, 255, 255))]),
]
ALPS_CONNECTOR = ("connector (thesis 5.5)", (160, 110, 215), 16, [((128, 70, 150), (142, 200, 255))])
ALPS_PLACES = [
    ("Weissfluhjoch (SLF test site)", 46.8330, 9.8060, "research station"),
    ("Davos Dorf", 46.8090, 9.8380, "village"),
    ("Davos Platz", 46.7950, 9.8230, "village"),
    ("SLF Davos", 46.8120, 9.8475, "institute"),
    ("Schatzalp", 46.7990, 9.8080, "hotel"),
    ("Parsenn", 46.8250, 9.8250, "ski area"),
]
# Main area on the NW (Parsenn) slopes; an island on the SE slopes across the Landwasser valley;
# a connector corridor across the valley. Frame metres (east, south).
ALPS_MAIN = [
    (150, 700), (1500, 150), (2900, 120), (4200, 200), (5600, 150), (6600, 500), (6500, 1300),
    (5500, 1800), (4800, 2600), (3900, 3400), (3300, 4400), (2700, 5500), (1800, 6400), (700, 6300),
    (150, 5000), (500, 3700), (100, 2400),
]
ALPS_ISLAND = [
    (5300, 4200), (6300, 3300), (7200, 2900), (7750, 3200), (7750, 5200), (7600, 6600), (6700, 7200),
    (5100, 7250), (4200, 6900), (4100, 5900), (4500, 5100),
]


def _valley_distance(xs, ys):
    """Signed distance in metres from the valley axis (positive on the NW side)."""
    p0, p1 = np.array([2200.0, 7300.0]), np.array([7800.0, 1400.0])
    d = (p1 - p0) / np.hypot(*(p1 - p0))
    return (xs - p0[0]) * d[1] - (ys - p0[1]) * d[0]


def draw_alps(path: Path) -> dict:
    """Draw maps/alps/source.png and return the make_map parameters."""
    fw, fh = int(ALPS_FRAME_M[0] / METRES_PER_PIXEL), int(ALPS_FRAME_M[1] / METRES_PER_PIXEL)
    cv = Canvas(fw, fh)
    ax = cv.ax
    ys, xs = (np.mgrid[0:fh, 0:fw] + 0.5) * METRES_PER_PIXEL
    s = _valley_distance(xs, ys)
    z = 1540 + 1150 * (1 - np.exp(-np.abs(s) / 1500)) * np.where(s > 0, 1.0, 0.92)
    z += 140 * smooth_noise((fh, fw), 30, 21) + 40 * smooth_noise((fh, fw), 8, 22)
    for name, la, lo, height, radius in (("Weissfluh", 46.8340, 9.8000, 420, 900),
                                         ("Jakobshorn", 46.7800, 9.8550, 300, 900),
                                         ("Pischa", 46.8100, 9.8980, 280, 800)):
        cx, cy = place_xy(ALPS_ANCHOR, la, lo)
        z += height * np.exp(-(np.hypot(xs - cx, ys - cy) / radius) ** 2)
    shade = hillshade(z, METRES_PER_PIXEL, altitude_deg=40)
    snow = colour_ramp(shade, [(0.0, (150, 166, 190)), (0.6, (222, 230, 240)), (1.0, (255, 255, 255))])
    forest_noise = smooth_noise((fh, fw), 12, 23)
    forest = (z > 1620) & (z < 2000 + 120 * forest_noise) & (forest_noise > -0.45)
    green = colour_ramp(shade, [(0.0, (34, 70, 44)), (1.0, (78, 128, 82))])
    rgb = np.where(forest[..., None], green, snow)
    floor = np.abs(s) < 260
    rgb[floor] = 0.5 * rgb[floor] + 0.5 * np.array([0.86, 0.87, 0.84])
    lake = np.hypot(*(np.array([xs, ys]) - place_xy(ALPS_ANCHOR, 46.8160, 9.8510)[:, None, None])
                    / np.array([420, 260])[:, None, None]) < 1
    rgb[lake] = np.array([110, 160, 210]) / 255
    cv.raster(rgb, zorder=0)

    gx = cv.px(np.stack([xs[0], np.zeros(fw)], 1))[:, 0]
    gy = cv.px(np.stack([np.zeros(fh), ys[:, 0]], 1))[:, 1]
    ax.contour(gx, gy, z, levels=np.arange(1600, 3200, 100), colors=["#8c8c99"], linewidths=0.45, zorder=2)

    # the river along the valley axis and the main road
    t = np.linspace(0, 1, 60)
    river = np.stack([2200 + t * 5600, 7300 - t * 5900], 1) + np.stack([np.zeros(60), 60 * np.sin(t * 17)], 1)
    rp = cv.px(river)
    cv.clip(ax.plot(rp[:, 0], rp[:, 1], color="#3a78c0", lw=1.8, zorder=3))
    road = cv.px(river + np.array([140, 90]))
    cv.clip(ax.plot(road[:, 0], road[:, 1], color="#444444", lw=1.6, zorder=3))
    rng = np.random.default_rng(24)
    for la, lo in ((46.8090, 9.8380), (46.7950, 9.8230)):
        cx, cy = place_xy(ALPS_ANCHOR, la, lo)
        for _ in range(26):
            bx, by = cv.px((cx + rng.normal(0, 230), cy + rng.normal(0, 170)))
            ax.add_patch(Rectangle((bx, by), rng.integers(4, 9), rng.integers(4, 8), color="#55504d", zorder=3))

    # danger zones: a smooth field quantised in four classes inside the areas of interest
    area_mask = np.zeros((fh, fw), np.uint8)
    main = smooth_polygon(ALPS_MAIN, seed=31, wobble_m=90) / METRES_PER_PIXEL
    island = smooth_polygon(ALPS_ISLAND, seed=32, wobble_m=90) / METRES_PER_PIXEL
    for poly in (main, island):
        cv2.fillPoly(area_mask, [np.round(poly * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    danger_field = 0.55 * smooth_noise((fh, fw), 28, 33) + 0.45 * np.tanh((z - 2250) / 300)
    inside = area_mask > 0
    cuts = np.quantile(danger_field[inside], [0.3, 0.62, 0.88])
    danger = np.digitize(danger_field, cuts)
    overlay = np.zeros((fh, fw, 4))
    for k, (_, colour, _, _) in enumerate(ALPS_DANGER):
        sel = inside & (danger == k)
        overlay[sel, :3] = np.array(colour) / 255
        overlay[sel, 3] = 0.78
    cv.raster(overlay, zorder=4)
    for poly in (main, island):
        cv.clip(ax.add_patch(Polygon(cv.px(poly * METRES_PER_PIXEL), closed=True, fill=False,
                                     edgecolor="#7a1010", lw=1.4, zorder=5)))
    # connector corridor across the valley, one cell wide, along the row of cell centres at 4750 m
    corridor = np.array([(3050, 4500), (5200, 4500), (5200, 5000), (3050, 5000)], dtype=float)
    ax.add_patch(Polygon(cv.px(corridor), closed=True, facecolor=np.array(ALPS_CONNECTOR[1]) / 255,
                         alpha=0.92, edgecolor="#4a2a80", lw=1.0, zorder=6))
    x, y = cv.px((4125, 4750))
    label(ax, (x, y - 40), "connector", fontsize=7.5, ha="center", va="center", style="italic", color="#3b1f6b")

    cv.frame_decorations(ALPS_ANCHOR, "Swiss Alps (Davos) \u2014 avalanche danger zones",
                         "Stand-in drawing for etnapatrol (not an official map or bulletin): terrain and "
                         "danger zones are synthetic, places at approximate positions. WGS84.", 0.01)
    offsets = {"Weissfluhjoch (SLF test site)": (10, -10, "left"), "Davos Dorf": (-10, -8, "right"),
               "Davos Platz": (-10, 8, "right"), "SLF Davos": (10, 8, "left"), "Schatzalp": (10, 0, "left"),
               "Parsenn": (10, 0, "left")}
    for name, la, lo, kind in ALPS_PLACES:
        x, y = cv.px(place_xy(ALPS_ANCHOR, la, lo))
        ax.plot([x], [y], marker="o" if kind in ("village", "hotel") else "^", markersize=6, color="black",
                markeredgecolor="white", markeredgewidth=0.8, linestyle="none", zorder=9)
        dx, dy, ha = offsets[name]
        label(ax, (x + dx, y + dy), name, ha=ha, va="center")
    x, y = cv.px(place_xy(ALPS_ANCHOR, 46.8160, 9.8510))
    label(ax, (x, y), "Davosersee", fontsize=7, style="italic", ha="center", va="center", color="#1d4f8a")
    x, y = cv.px((5200, 2700))
    label(ax, (x, y), "Landwasser", fontsize=7.5, style="italic", ha="center", va="center", color="#1d4f8a",
          rotation=44)

    entries = [("patch", np.array(c) / 255, lbl, 0.78) for lbl, c, _, _ in ALPS_DANGER]
    entries += [("patch", np.array(ALPS_CONNECTOR[1]) / 255, "connector corridor", 0.92),
                ("line", "#7a1010", "area boundary", 1.4), ("patch", "#4e8052", "forest"),
                ("patch", "#6ea0d2", "lake"), ("line", "#3a78c0", "river", 1.8),
                ("line", "#444444", "road", 1.6), ("o", "black", "village, hotel"), ("^", "black", "summit station")]
    y = cv.legend(entries, cv.roi[1] + 100, "Avalanche danger")
    ax.text(cv.roi[2] + 22, y + 20, "The area east of the\nvalley is disconnected;\nthe connector joins it\n"
            "(minimal interest).\n\nDrawn by\nscripts/draw_maps.py", fontsize=7.5, va="top")
    image = cv.to_array(noise_seed=41)
    cv2.imwrite(str(path), image)

    classes = [InterestClass(lbl, level, ranges) for lbl, _, level, ranges in ALPS_DANGER]
    classes.append(InterestClass(ALPS_CONNECTOR[0], ALPS_CONNECTOR[2], ALPS_CONNECTOR[3], connector=True))
    all_ranges = [r for c in classes for r in c.hsv_ranges]
    return dict(
        cell_size_m=500.0, map_width_m=ALPS_FRAME_M[0], map_height_m=ALPS_FRAME_M[1], roi=cv.roi,
        hsv_ranges=all_ranges, median_ksize=5, fill_threshold=0.5,
        interest_classes=classes, interest_aggregation="majority",
        takeoff="Weissfluhjoch (SLF test site)",
        anchor=ALPS_ANCHOR, places=[{"name": n, "lat": la, "lon": lo, "kind": k} for n, la, lo, k in ALPS_PLACES],
        name="alps",
        extra_metadata={
            "title": "Swiss Alps (Davos) avalanche danger zones",
            "interest_formula": (
                "R_abs0 from the colour class with the most pixels in the cell (ties to the higher level): "
                "danger 1 (low) 64, 2 (moderate) 128, 3 (considerable) 191, 4 (high) 255; connector "
                "corridor 16 (minimal interest, thesis 5.5 workaround); 0 outside"),
            "provenance": (
                "Stand-in for the avalanche map of a Swiss security institution used in the thesis "
                "(thesis 5.5, Fig. 5.30), which is not available. source.png is drawn by "
                "scripts/draw_maps.py: synthetic terrain around Davos, danger zones as a smooth random "
                "field quantised to the four colours of the European avalanche danger scale, an area "
                "east of the Landwasser valley disconnected from the rest and joined by a connector "
                "corridor. Not an official map or bulletin."),
        },
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=("etna", "alps"), help="draw one map only")
    parser.add_argument("--out", type=Path, default=REPO / "maps", help="folder of map folders (default: maps/)")
    args = parser.parse_args(argv)
    for name, draw in (("etna", draw_etna), ("alps", draw_alps)):
        if args.only and args.only != name:
            continue
        folder = args.out / name
        folder.mkdir(parents=True, exist_ok=True)
        params = draw(folder / "source.png")
        m = make_map(folder / "source.png", folder, **params)
        levels, counts = np.unique(m.interest[m.grid], return_counts=True)
        print(f"{name}: {m.shape[0]} x {m.shape[1]}, {m.n_flyable} flyable, take-off {m.takeoff}, "
              f"interest levels {dict(zip(levels.astype(int).tolist(), counts.tolist()))}, "
              f"connectors {len(m.connector_cells)}")


if __name__ == "__main__":
    main()
