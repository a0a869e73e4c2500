"""A broad concave test set for the light curve engines and an adaptive ray-cast reference.

Shapes (trimesh primitives and manifold3d booleans; none of them is among the project's
bundled models, which the engine was developed on):

- ``wall_on_plate``: a tall thin wall standing on a large plate (a wall shadowing a large face)
- ``open_box``: a box hollowed from the top (a deep rectangular interior)
- ``cup``: a cylinder hollowed from the top (a round cup interior)
- ``hollow_sphere``: a sphere with a closed spherical cavity opened by a narrow bore
- ``plate_stack``: three thin parallel plates, not touching (thin plates, multi-body)
- ``cross``: three orthogonal boxes (concave corners everywhere)
- ``open_sheet``: an open, one-sided square sheet hovering over a box (two-sided faces)
- ``sat_panels``: a bus with two Sun-tracking panels on booms and a fixed dish (moving parts)
- ``gear``: a 40-tooth gear with a hub bore, ~10^4 faces (high face count)
- ``torus``: a torus (a smooth self-shadowing ring)

:func:`build_dense_cases`: cup, torus, open box and wall on plate again at ~10^4 faces (speed
benchmarks).

The reference (:func:`ray_reference`) is a ray cast through trimesh/Embree: every lit and
facing face is sampled at the 4**2 equal-area sub-triangle centroids; a face whose
samples disagree (partly shadowed or hidden) is resampled at 4**5 = 1024 points, and the
difference between its level-4 and level-5 fractions is the reference's own uncertainty.
Faces are split beforehand so that no edge is longer than R/6 (R the bounding radius),
so 16 samples resolve a shadow sliver wider than about R/25.
"""
from __future__ import annotations

import numpy as np
import trimesh

from lcsim_core.brdf import Material, reflectance_matrix
from lcsim_core.shape import Assembly, Part, Shape

LAMBERT = Material("lambert", "lambertian", {"C_d": 0.6})
PAINT = Material("paint", "phong_modified", {"C_d": 0.5, "C_s": 0.3, "n": 8.0})
PANEL = Material("panel", "cook_torrance", {"C_d": 0.15, "C_s": 0.5, "roughness": 0.3})


def _bool(op, *meshes):
    return trimesh.boolean.boolean_manifold(list(meshes), op)


def _box(ext, at=(0.0, 0.0, 0.0)):
    return trimesh.creation.box(ext, trimesh.transformations.translation_matrix(at))


def _shape(mesh, name, mat=PAINT, max_edge=None):
    if max_edge is not None:
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge)
        mesh = trimesh.Trimesh(v, f, process=True)
    return Shape(mesh, [mat], name=name)


def _wall_on_plate():
    return _bool("union", _box((2.0, 2.0, 0.1)), _box((0.1, 1.6, 1.0), (0.3, 0.0, 0.55)))


def _open_box():
    return _bool("difference", _box((1.6, 1.2, 1.0)), _box((1.4, 1.0, 1.0), (0.0, 0.0, 0.15)))


def _cup(sections):
    outer = trimesh.creation.cylinder(0.8, 1.2, sections=sections)
    inner = trimesh.creation.cylinder(0.65, 1.2, sections=sections,
                                      transform=trimesh.transformations.translation_matrix((0, 0, 0.2)))
    return _bool("difference", outer, inner)


def build_cases(include=None) -> dict:
    """name -> Shape or Assembly (built in a second or two; manifold3d for the booleans)."""
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    if want("wall_on_plate"):
        c["wall_on_plate"] = _shape(_wall_on_plate(), "wall_on_plate", LAMBERT, 0.25)
    if want("open_box"):
        c["open_box"] = _shape(_open_box(), "open_box", PAINT, 0.25)
    if want("cup"):
        c["cup"] = _shape(_cup(48), "cup", LAMBERT, 0.25)
    if want("hollow_sphere"):
        bore = trimesh.creation.cylinder(0.2, 2.0, sections=32,
                                         transform=trimesh.transformations.translation_matrix((0, 0, 0.6)))
        m = _bool("difference", trimesh.creation.icosphere(3, 1.0), trimesh.creation.icosphere(3, 0.8), bore)
        c["hollow_sphere"] = _shape(m, "hollow_sphere", PAINT)
    if want("plate_stack"):
        m = trimesh.util.concatenate([_box((1.6, 1.2, 0.04), (0.1 * k, 0.0, 0.35 * k)) for k in (-1, 0, 1)])
        c["plate_stack"] = _shape(m, "plate_stack", PAINT, 0.25)
    if want("cross"):
        m = _bool("union", _box((1.8, 0.3, 0.3)), _box((0.3, 1.4, 0.3)), _box((0.3, 0.3, 1.0)))
        c["cross"] = _shape(m, "cross", LAMBERT, 0.2)
    if want("open_sheet"):
        sheet = trimesh.Trimesh([[-0.8, -0.8, 0.5], [0.8, -0.8, 0.5], [0.8, 0.8, 0.6], [-0.8, 0.8, 0.6]],
                                [[0, 1, 2], [0, 2, 3]])
        m = trimesh.util.concatenate([sheet, _box((0.8, 0.8, 0.6), (0.1, 0.0, -0.2))])
        v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, 0.25)
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c["open_sheet"] = Shape(trimesh.Trimesh(v, f, process=False), [PAINT], name="open_sheet")
    if want("sat_panels"):
        bus = _bool("union", _box((0.8, 0.8, 1.0)), _box((0.06, 2.6, 0.06)))
        dish = _bool("difference", trimesh.creation.icosphere(3, 0.5),
                     trimesh.creation.icosphere(3, 0.46), _box((1.2, 1.2, 1.2), (0.0, 0.0, 0.85)))
        dish.apply_translation((0.0, 0.0, 0.3))
        bus = _bool("union", bus, dish)
        parts = [Part("bus", _shape(bus, "bus", PAINT, 0.3))]
        for sign in (1.0, -1.0):
            panel = _box((0.7, 0.9, 0.03), (0.0, sign * 1.0, 0.0))
            parts.append(Part(f"panel{sign:+.0f}", _shape(panel, f"panel{sign:+.0f}", PANEL, 0.2),
                              axis=(0.0, 1.0, 0.0), pivot=(0.0, sign * 0.5, 0.0), tracking="sun",
                              normal=(0.0, 0.0, 1.0), angle_rad=np.radians(10.0)))
        c["sat_panels"] = Assembly(parts, name="sat_panels")
    if want("gear"):
        teeth = [_box((0.16, 0.12, 0.25), (np.cos(t) * 0.95, np.sin(t) * 0.95, 0.0)) for t in
                 np.linspace(0, 2 * np.pi, 40, endpoint=False)]
        for t, b in zip(np.linspace(0, 2 * np.pi, 40, endpoint=False), teeth):
            b.apply_transform(trimesh.transformations.rotation_matrix(t, (0, 0, 1), (np.cos(t) * 0.95,
                                                                                   np.sin(t) * 0.95, 0)))
        disk = trimesh.creation.cylinder(0.9, 0.25, sections=160)
        bore = trimesh.creation.cylinder(0.3, 0.6, sections=64)
        hub = trimesh.creation.cylinder(0.45, 0.6, sections=64)
        m = _bool("difference", _bool("union", disk, hub, *teeth), bore)
        c["gear"] = _shape(m, "gear", PAINT, 0.12)
    if want("torus"):
        c["torus"] = _shape(trimesh.creation.torus(0.7, 0.3, major_sections=64, minor_sections=32), "torus",
                            LAMBERT)
    return c


def build_dense_cases(include=None) -> dict:
    """~10^4-face versions of concave shapes of :func:`build_cases` (finer subdivision, more
    sections), for the speed benchmarks: name -> Shape."""
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    if want("cup_10k"):
        c["cup_10k"] = _shape(_cup(64), "cup_10k", LAMBERT, 0.19)
    if want("torus_10k"):
        c["torus_10k"] = _shape(trimesh.creation.torus(0.7, 0.3, major_sections=128, minor_sections=40),
                                "torus_10k", LAMBERT)
    if want("open_box_10k"):
        c["open_box_10k"] = _shape(_open_box(), "open_box_10k", PAINT, 0.088)
    if want("wall_on_plate_10k"):
        c["wall_on_plate_10k"] = _shape(_wall_on_plate(), "wall_on_plate_10k", LAMBERT, 0.103)
    return c


def build_fresh_cases(include=None) -> dict:
    """Five more concave shapes, built on 2026-12-15 after every constant of the raster engine's error
    estimates was set, to check those estimates on shapes that nothing was ever developed or
    inspected on (tests/bench/bench_estimate.py ``FRESH_SHAPES``): name -> Shape.

    - ``l_bracket``: an L profile with a triangular gusset (two walls meeting, a wedge shadowing both)
    - ``truss``: a cubic frame of twelve thin beams (many thin shadows across thin faces)
    - ``ziggurat``: four stacked boxes with a round well in the top (steps shadowing steps; a
      glossy Cook-Torrance paint)
    - ``dish_feed``: an open spherical dish shell with a feed on three struts above it
    - ``fin_array``: a base plate with six parallel fins (walls shadowing walls repeatedly)
    """
    from shapely.geometry import Polygon
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    if want("l_bracket"):
        wedge = trimesh.creation.extrude_polygon(Polygon([(0, 0), (0.7, 0), (0, 0.7)]), 0.08)
        wedge.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
        wedge.apply_translation((-0.6, 0.04, -0.4))
        m = _bool("union", _box((1.2, 1.0, 0.08), (0.0, 0.0, -0.44)), _box((0.08, 1.0, 1.0), (-0.64, 0.0, 0.0)),
                  wedge)
        c["l_bracket"] = _shape(m, "l_bracket", PAINT, 0.2)
    if want("truss"):
        beams = []
        for ax in range(3):
            for s1 in (-0.5, 0.5):
                for s2 in (-0.5, 0.5):
                    ext = [0.06, 0.06, 0.06]
                    ext[ax] = 1.06
                    at = [s1, s2]
                    at.insert(ax, 0.0)
                    beams.append(_box(ext, at))
        c["truss"] = _shape(_bool("union", *beams), "truss", LAMBERT, 0.2)
    if want("ziggurat"):
        steps = [_box((1.6 - 0.35 * k, 1.6 - 0.35 * k, 0.25), (0.0, 0.0, 0.25 * k)) for k in range(4)]
        well = trimesh.creation.cylinder(0.18, 0.5, sections=32,
                                         transform=trimesh.transformations.translation_matrix((0, 0, 0.8)))
        c["ziggurat"] = _shape(_bool("difference", _bool("union", *steps), well), "ziggurat", PANEL, 0.2)
    if want("dish_feed"):
        dish = _bool("difference", trimesh.creation.icosphere(3, 1.0), trimesh.creation.icosphere(3, 0.95),
                     _box((2.2, 2.2, 2.2), (0.0, 0.0, 0.6)))
        feed = trimesh.creation.cylinder(0.12, 0.25, sections=24,
                                         transform=trimesh.transformations.translation_matrix((0, 0, -0.2)))
        struts = []
        for t in np.radians([90.0, 210.0, 330.0]):
            a, b = np.array([0.0, 0.0, -0.2]), np.array([0.62 * np.cos(t), 0.62 * np.sin(t), -0.78])
            struts.append(trimesh.creation.cylinder(0.025, segment=np.array([a, b]), sections=8))
        c["dish_feed"] = _shape(_bool("union", dish, feed, *struts), "dish_feed", PAINT, 0.2)
    if want("fin_array"):
        fins = [_box((0.05, 1.2, 0.6), (x, 0.0, 0.32)) for x in np.linspace(-0.6, 0.6, 6)]
        c["fin_array"] = _shape(_bool("union", _box((1.5, 1.4, 0.06)), *fins), "fin_array", LAMBERT, 0.2)
    return c


def build_fresh2_cases(include=None) -> dict:
    """Four more concave shapes, built on 2026-12-15 at 16:55 UTC after the first fresh set
    (:func:`build_fresh_cases`) had been looked at, for a second clean check of the raster
    estimates (tests/bench/bench_estimate.py ``FRESH2_SHAPES``): name -> Shape.

    - ``star_prism``: a six-pointed star extruded (re-entrant vertical walls; glossy Cook-Torrance)
    - ``bored_block``: a block with three orthogonal through-bores of different radii
    - ``i_beam``: an I-beam (two flanges shadowing the web)
    - ``pocket_slab``: a slab with a 2 x 2 array of square pockets (four shallow box interiors)
    """
    from shapely.geometry import Polygon
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    if want("star_prism"):
        t = np.radians(np.arange(12) * 30.0)
        rad = np.where(np.arange(12) % 2 == 0, 0.9, 0.45)
        star = trimesh.creation.extrude_polygon(Polygon(np.c_[rad * np.cos(t), rad * np.sin(t)]), 0.6)
        c["star_prism"] = _shape(star, "star_prism", PANEL, 0.2)
    if want("bored_block"):
        bores = [trimesh.creation.cylinder(rr, 2.0, sections=32, transform=tf) for rr, tf in (
            (0.3, trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))),
            (0.22, trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0))),
            (0.15, trimesh.transformations.translation_matrix((0.35, 0.3, 0.0))))]
        c["bored_block"] = _shape(_bool("difference", _box((1.2, 1.0, 0.8)), *bores), "bored_block", PAINT, 0.2)
    if want("i_beam"):
        m = _bool("union", _box((1.6, 0.8, 0.08), (0, 0, 0.31)), _box((1.6, 0.8, 0.08), (0, 0, -0.31)),
                  _box((1.6, 0.06, 0.56)))
        c["i_beam"] = _shape(m, "i_beam", LAMBERT, 0.2)
    if want("pocket_slab"):
        pockets = [_box((0.5, 0.5, 0.3), (x, y, 0.15)) for x in (-0.33, 0.33) for y in (-0.33, 0.33)]
        c["pocket_slab"] = _shape(_bool("difference", _box((1.5, 1.5, 0.4)), *pockets), "pocket_slab", PAINT, 0.2)
    return c



def build_fresh3_cases(include=None) -> dict:
    """Four more concave shapes, built on 2026-12-15 at 18:30 UTC, before anything was run on them, to
    check the raster engine's spot-checked per-call estimate (render.spot_check_estimate) on shapes
    held out from its development (tests/bench/bench_estimate.py ``FRESH3_SHAPES``): name -> Shape.

    - ``crenel_ring``: a thick ring with eight merlons on its rim (a round interior, teeth shadowing
      teeth)
    - ``honeycomb``: a hexagonal slab with seven hexagonal blind cells (many small cup interiors; glossy
      Cook-Torrance)
    - ``dish_bus``: a box bus with a panel on a boom and an open dish shell on its face (a multi-part
      assembly in one rigid mesh)
    - ``t_slot``: a block with a T-slot channel along it (an undercut: the slot's lips shadow its floor)
    """
    from shapely.geometry import Polygon
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    tr = trimesh.transformations
    if want("crenel_ring"):
        ring = _bool("difference", trimesh.creation.cylinder(0.8, 0.6, sections=48),
                     trimesh.creation.cylinder(0.55, 0.8, sections=48))
        merlons = []
        for t in np.radians(np.arange(8) * 45.0):
            m = _box((0.22, 0.18, 0.25))
            m.apply_transform(tr.rotation_matrix(t, (0, 0, 1)) @ tr.translation_matrix((0.675, 0.0, 0.42)))
            merlons.append(m)
        c["crenel_ring"] = _shape(_bool("union", ring, *merlons), "crenel_ring", PAINT, 0.2)
    if want("honeycomb"):
        def hexagon(r):
            t = np.radians(np.arange(6) * 60.0 + 30.0)
            return Polygon(np.c_[r * np.cos(t), r * np.sin(t)])
        slab = trimesh.creation.extrude_polygon(hexagon(1.0), 0.35)
        cells = []
        for x, y in [(0.0, 0.0)] + [(0.52 * np.cos(a), 0.52 * np.sin(a)) for a in np.radians(np.arange(6) * 60.0)]:
            cell = trimesh.creation.extrude_polygon(hexagon(0.22), 0.4)
            cell.apply_translation((x, y, 0.1))
            cells.append(cell)
        c["honeycomb"] = _shape(_bool("difference", slab, *cells), "honeycomb", PANEL, 0.2)
    if want("dish_bus"):
        shell = _bool("difference", trimesh.creation.icosphere(3, 0.5), trimesh.creation.icosphere(3, 0.47),
                      _box((1.2, 1.2, 1.2), (0.0, 0.0, 0.3)))
        shell.apply_translation((0.0, 0.0, 0.78))
        m = _bool("union", _box((0.7, 0.7, 0.7)), shell, _box((0.06, 0.06, 0.5), (0.0, 0.0, 0.5)),
                  _box((0.05, 0.6, 0.05), (0.0, 0.62, 0.0)), _box((0.5, 0.9, 0.03), (0.0, 1.35, 0.0)))
        c["dish_bus"] = _shape(m, "dish_bus", LAMBERT, 0.2)
    if want("t_slot"):
        slot = _bool("union", _box((1.8, 0.18, 0.4), (0.0, 0.0, 0.35)), _box((1.8, 0.5, 0.16), (0.0, 0.0, 0.1)))
        c["t_slot"] = _shape(_bool("difference", _box((1.4, 1.0, 0.6), (0.0, 0.0, 0.2)), slot), "t_slot", PAINT,
                             0.2)
    return c



def build_fresh4_cases(include=None) -> dict:
    """Four more concave shapes, built on 2026-12-15 at 18:15 UTC after the spot-checked estimate's
    last change (the exact Î in its denominator, found on the fresh2 shapes) and before anything was
    run on them: its final held-out check (tests/bench/bench_estimate.py ``FRESH4_SHAPES``).

    - ``nested_frames``: two square frames of thin beams, one above the other (thin beams shadowing
      thin beams)
    - ``stepped_well``: a block with an inverted-pyramid stepped pit (a stepped cup interior; glossy
      Cook-Torrance)
    - ``pin_plate``: a plate with a 3 x 4 array of cylindrical pins (curved pins shadowing a plane)
    - ``arch_block``: a block with a round-arched tunnel and a wall along its top
    """
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    tr = trimesh.transformations
    if want("nested_frames"):
        beams = []
        for half, z in ((0.8, 0.0), (0.5, 0.45)):
            for sgn in (-1.0, 1.0):
                beams.append(_box((2 * half + 0.08, 0.08, 0.08), (0.0, sgn * half, z)))
                beams.append(_box((0.08, 2 * half + 0.08, 0.08), (sgn * half, 0.0, z)))
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                beams.append(trimesh.creation.cylinder(0.03, segment=np.array([[0.8 * sx, 0.8 * sy, 0.0],
                                                                                [0.5 * sx, 0.5 * sy, 0.45]]),
                                                       sections=8))
        c["nested_frames"] = _shape(_bool("union", *beams), "nested_frames", LAMBERT, 0.2)
    if want("stepped_well"):
        pit = _bool("union", *[_box((1.2 - 0.3 * k, 1.2 - 0.3 * k, 0.3), (0.0, 0.0, 0.5 - 0.2 * k))
                               for k in range(3)])
        c["stepped_well"] = _shape(_bool("difference", _box((1.5, 1.5, 0.8), (0.0, 0.0, 0.2)), pit),
                                   "stepped_well", PANEL, 0.2)
    if want("pin_plate"):
        pins = [trimesh.creation.cylinder(0.06, 0.5, sections=16,
                                          transform=tr.translation_matrix((x, y, 0.28)))
                for x in np.linspace(-0.6, 0.6, 4) for y in np.linspace(-0.4, 0.4, 3)]
        c["pin_plate"] = _shape(_bool("union", _box((1.6, 1.2, 0.06)), *pins), "pin_plate", PAINT, 0.2)
    if want("arch_block"):
        tunnel = trimesh.creation.cylinder(0.3, 1.4, sections=32, transform=tr.rotation_matrix(np.pi / 2, (1, 0, 0)))
        m = _bool("union", _bool("difference", _box((1.0, 1.2, 0.7), (0.0, 0.0, 0.15)), tunnel,
                                 _box((0.6, 1.4, 0.2), (0.0, 0.0, -0.1))),
                  _box((1.0, 0.08, 0.5), (0.0, 0.3, 0.75)))
        c["arch_block"] = _shape(m, "arch_block", PAINT, 0.2)
    return c



def build_fresh5_cases(include=None) -> dict:
    """Four more concave shapes, built on 2026-12-15 at 18:20 UTC before the spot check's third form
    (3 sqrt n steps, the 98 % fit) was fitted and before anything was run on them: its clean held-out
    check (tests/bench/bench_estimate.py ``FRESH5_SHAPES``).

    - ``louvre``: a square frame with five tilted slats (parallel tilted plates shadowing each other)
    - ``tube_cross``: two open-ended tubes crossing at right angles, each wall closing the other's bore
      at the crossing (tube interiors seen end-on; a sealed cavity in the middle)
    - ``spiral_steps``: eight steps around a central column, each higher than the last (a helical
      concavity; glossy Cook-Torrance)
    - ``grille``: a thick plate with a 3 x 3 grid of square through-holes (deep through-holes)
    """
    c = {}
    want = (lambda n: True) if include is None else (lambda n: n in include)
    tr = trimesh.transformations
    if want("louvre"):
        parts = [_box((1.2, 0.08, 1.2), (0.0, 0.0, 0.0))]
        frame = _bool("difference", _box((1.4, 0.3, 1.4)), _box((1.2, 0.5, 1.2)))
        for z in np.linspace(-0.45, 0.45, 5):
            slat = _box((1.25, 0.26, 0.03))
            slat.apply_transform(tr.translation_matrix((0.0, 0.0, z)) @ tr.rotation_matrix(np.radians(35.0), (1, 0, 0)))
            parts.append(slat)
        c["louvre"] = _shape(_bool("union", frame, *parts[1:]), "louvre", PAINT, 0.2)
    if want("tube_cross"):
        def tube(rot):
            t = _bool("difference", trimesh.creation.cylinder(0.25, 1.6, sections=32),
                      trimesh.creation.cylinder(0.2, 1.8, sections=32))
            t.apply_transform(rot)
            return t
        m = _bool("union", tube(tr.rotation_matrix(np.pi / 2, (0, 1, 0))), tube(tr.rotation_matrix(np.pi / 2, (1, 0, 0))))
        c["tube_cross"] = _shape(m, "tube_cross", LAMBERT, 0.2)
    if want("spiral_steps"):
        parts = [trimesh.creation.cylinder(0.12, 1.2, sections=24, transform=tr.translation_matrix((0, 0, 0.6)))]
        for k in range(8):
            st = _box((0.55, 0.22, 0.06), (0.38, 0.0, 0.0))
            st.apply_transform(tr.translation_matrix((0, 0, 0.1 + 0.13 * k)) @ tr.rotation_matrix(np.radians(45.0 * k),
                                                                                                     (0, 0, 1)))
            parts.append(st)
        c["spiral_steps"] = _shape(_bool("union", *parts), "spiral_steps", PANEL, 0.2)
    if want("grille"):
        holes = [_box((0.26, 0.26, 0.6), (x, y, 0.0)) for x in (-0.4, 0.0, 0.4) for y in (-0.4, 0.0, 0.4)]
        c["grille"] = _shape(_bool("difference", _box((1.4, 1.4, 0.35)), *holes), "grille", PAINT, 0.2)
    return c


def random_geometries(rng, n, grazing_share=0.25, high_phase_share=0.25):
    """(L, O) body-frame unit vectors: uniform pairs, plus pairs at phase angles 120-175 deg
    and pairs where L or O lies within 5 deg of a body axis plane (grazing on box faces)."""
    def unit(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1)[:, None]
    L, O = unit(n), unit(n)
    k1, k2 = int(n * high_phase_share), int(n * grazing_share)
    # high phase: O at 120-175 deg from L
    ph = np.radians(rng.uniform(120.0, 175.0, k1))
    perp = np.cross(L[:k1], unit(k1))
    perp /= np.linalg.norm(perp, axis=1)[:, None]
    O[:k1] = np.cos(ph)[:, None] * L[:k1] + np.sin(ph)[:, None] * perp
    # grazing: one component of L near 0 (Sun within 5 deg of a face plane of the boxes)
    g = slice(k1, k1 + k2)
    ax = rng.integers(0, 3, k2)
    Lg = L[g].copy()
    Lg[np.arange(k2), ax] = np.sin(np.radians(rng.uniform(-5.0, 5.0, k2)))
    L[g] = Lg / np.linalg.norm(Lg, axis=1)[:, None]
    return L, O


def _centroids(level):
    n = 2 ** level
    pts = []
    for i in range(n):
        for j in range(n - i):
            pts.append(((i + 1 / 3) / n, (j + 1 / 3) / n))
            if i + j < n - 1:
                pts.append(((i + 2 / 3) / n, (j + 2 / 3) / n))
    uv = np.array(pts)
    return np.column_stack([1.0 - uv.sum(axis=1), uv])


def ray_reference(obj, L, O, part_rotations=None, levels=(2, 4, 5)):
    """(Î (n,), uncertainty (n,)) m² by adaptive Embree ray casting (see the module docstring).

    Open surfaces are two-sided (each face reflects from the side facing the observer),
    as the shadowed engine treats them. ``levels`` = (detect, coarse, fine): every lit and
    facing face is sampled at 4**detect points; a face whose samples disagree is resampled at
    4**coarse and 4**fine points, the fine fractions are used and |fine - coarse| is the
    stated uncertainty (the default is the bench's (2, 4, 5); the clip engine's checks raise it).
    """
    lv_detect, lv_coarse, lv_fine = levels
    from lcsim_core.render import _ray_intersector
    if isinstance(obj, Assembly):
        shape, fp, piv = obj.merged, obj.face_part, obj.pivots
        rot = obj.rotations(L) if part_rotations is None else part_rotations
    else:
        shape, fp, piv = obj, np.zeros(obj.n_faces, dtype=int), np.zeros((1, 3))
        rot = np.broadcast_to(np.eye(3), (1, len(L), 3, 3))
    two_sided = not shape.is_closed
    mats = shape.face_materials()
    tri0 = shape.vertices[shape.faces]
    radius = float(np.linalg.norm(tri0.reshape(-1, 3), axis=1).max()) + float(np.linalg.norm(piv, axis=1).max())
    eps = 1e-6 * radius
    b_lo, b4, b5 = _centroids(lv_detect), _centroids(lv_coarse), _centroids(lv_fine)
    static = rot.shape[0] == 1 and np.allclose(rot[0], np.eye(3))
    inter = _ray_intersector(shape.mesh) if static else None
    out, unc = np.zeros(len(L)), np.zeros(len(L))
    for j in range(len(L)):
        R = rot[:, j][fp]
        p0 = piv[fp][:, None, :]
        tri = p0 + np.einsum("mab,mvb->mva", R, tri0 - p0)
        nrm = np.einsum("mab,mb->ma", R, shape.normals)
        if not static:
            inter = _ray_intersector(trimesh.Trimesh(tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3),
                                                     process=False))
        if two_sided:
            nrm = nrm * np.where(nrm @ O[j] < 0.0, -1.0, 1.0)[:, None]
        G = np.zeros(len(tri))
        for mat in set(mats):
            ix = np.flatnonzero([mm is mat for mm in mats])
            G[ix] = reflectance_matrix(nrm[ix], L[j:j + 1], O[j:j + 1], mat)[0]
        act = np.flatnonzero(G > 0.0)
        if len(act) == 0:
            continue

        def frac(bary, faces):
            pts = (np.einsum("kv,mva->mka", bary, tri[faces]) + eps * nrm[faces][:, None, :]).reshape(-1, 3)
            ok = ~inter.intersects_any(pts, np.broadcast_to(L[j], pts.shape))
            ok &= ~inter.intersects_any(pts, np.broadcast_to(O[j], pts.shape))
            return ok.reshape(len(faces), len(bary)).mean(axis=1)

        f = frac(b_lo, act)
        part = np.flatnonzero((f > 0.0) & (f < 1.0))
        if len(part):
            f4 = frac(b4, act[part])
            f5 = frac(b5, act[part])
            f[part] = f5
            unc[j] = np.sum(shape.areas[act[part]] * G[act[part]] * np.abs(f5 - f4))
        out[j] = np.sum(shape.areas[act] * G[act] * f)
    return out, unc


def error_metric(got, ref):
    """|Î - Î_ref| / max(Î_ref, 0.1 median Î_ref) (the issue's metric)."""
    floor = 0.1 * np.median(ref)
    return np.abs(got - ref) / np.maximum(ref, floor)
