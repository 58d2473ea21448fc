#!/usr/bin/env python3
"""Generate scenes/easy_background.gltf (+ .toml): an object on a plain background.

Usage:  python3 scenes/generate_easy_background.py   (output next to this file)

The scene where adaptive sampling should shine (issue 13): about four fifths of the image is
a plain emissive backdrop, seen directly and noiseless (radiance 0.6, black base colour, so a
path that reaches it ends there), in front of which a white Lambertian sphere and an orange box
float, lit by that backdrop from behind and by a small, bright key light above and to the
right: every pixel of the objects is noisy, every background pixel is exact after one sample.
No floor, no environment. 256x256, depth 18 (the shared scenes' settings).

Uses generate.py's helpers (standard library only); deterministic output. The reference,
easy_background_reference.exr, is lodestar's own MIS render at high spp (see README.md).
"""

import math

import generate as G


def scene_easy_background():
    g = G.Gltf('datauri', index_type=G.U16)
    m_backdrop = g.material(G.emitter("backdrop_emitter", (0.6, 0.6, 0.6)))
    m_white = g.material(G.lambert("white_lambert", (0.8, 0.8, 0.8)))
    m_orange = g.material(G.lambert("orange_lambert", (0.8, 0.4, 0.1)))
    m_key = g.material(G.emitter("key_light", (20.0, 19.0, 17.0)))
    # The backdrop: a 6 m square at z = -2.5 facing the camera (+Z), filling the frame.
    back = g.geometry("backdrop", G.quad((0.0, 0.0, -2.5), (3.0, 0.0, 0.0), (0.0, 3.0, 0.0)))
    g.node("backdrop", mesh=g.mesh("backdrop", [(back, m_backdrop)]))
    sph = g.geometry("sphere", G.uv_sphere(1.0, 48, 24))
    g.node("sphere", mesh=g.mesh("sphere", [(sph, m_white)]),
           translation=(-0.25, 0.0, 0.0), scale=(0.6, 0.6, 0.6))
    cube = g.geometry("box", G.box((0.5, 0.5, 0.5)))
    g.node("box", mesh=g.mesh("box", [(cube, m_orange)]), translation=(0.65, -0.45, 0.45),
           rotation=G.quat_axis_angle((0, 1, 0), math.radians(30)))
    # The key light: a 0.6 m square, its emitting face turned to the objects.
    pos = (1.8, 2.2, 2.0)
    d = G.normalize(G.sub((0.0, 0.0, 0.0), pos))
    un = G.normalize(G.cross(d, (0.0, 1.0, 0.0)))
    u = G.mul(un, 0.3)
    v = G.mul(G.normalize(G.cross(d, un)), 0.3)
    key = G.quad(pos, u, v)
    assert G.dot(key["nrm"][0], d) > 0.9999, "the key light faces the objects"
    key_geo = g.geometry("key", key)
    g.node("key_light", mesh=g.mesh("key_light", [(key_geo, m_key)]))
    g.camera("camera", (0.0, 0.3, 4.2), (0.0, 0.0, 0.0), math.radians(40.0), 1.0)
    G.write_gltf("easy_background.gltf", g)
    doc = G.validate_gltf(G.OUT / "easy_background.gltf")
    G.check_framing(doc, [(-0.85, 0.0, 0.0), (0.35, 0.6, 0.0), (0.9, -0.7, 0.45)])
    G.write_toml(
        "easy_background",
        "An object on a plain background (issue 13): a white sphere and an orange box in "
        "front of a noiseless emissive backdrop that fills ~80% of the frame. Reference: "
        "easy_background_reference.exr (lodestar MIS, see README.md).",
        "easy_background.gltf", 256, 256, 64)
    toml = (G.OUT / "easy_background.toml").read_text()
    toml = toml.replace("\n[output]", "\n[integrator]\nmax_depth = 18\n\n[output]")
    G.write("easy_background.toml", toml.encode("utf-8"))


if __name__ == "__main__":
    scene_easy_background()
    for name in G.WRITTEN:
        print("  %-26s %9d bytes" % (name, (G.OUT / name).stat().st_size))
