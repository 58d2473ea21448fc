"""Renders a glTF with Cycles (CPU, no denoising) through Blender's glTF importer.
usage: python cycles_render.py scene.gltf out.exr spp seed world_rgb(0 or 1) res [DISTRIBUTION] [KEY=VALUE ...]
DISTRIBUTION (optional; "-" keeps the importer's) overrides the microfacet distribution of every
Principled BSDF the importer made: GGX (single scattering, as lodestar) or MULTI_GGX (Blender's
default). Options:
  bounces=N      max_bounces and every per-lobe cap (default 16 = lodestar max_depth 18)
  onesided=1     emission of materials the importer marked backface-culled (glTF doubleSided
                 false) is made one-sided explicitly: strength x (1 - Backfacing) (Cycles'
                 mesh emission is otherwise two-sided; light-tree sampling stays AUTO)
  threshold=X    light_sampling_threshold (Blender's default 0.01; 0 = never skip a light sample)"""
import bpy, sys
scene_path, out, spp, seed, world, res = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
extra = sys.argv[7:]
opts = dict(a.split("=", 1) for a in extra if "=" in a)
dist = [a for a in extra if "=" not in a and a != "-"]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=scene_path)
if dist:
    for m in bpy.data.materials:
        for n in (m.node_tree.nodes if m.node_tree else []):
            if n.type == 'BSDF_PRINCIPLED':
                n.distribution = dist[0]
                print("distribution", m.name, n.distribution)
if opts.get("onesided") == "1":
    for m in bpy.data.materials:
        if not (m.use_backface_culling and m.node_tree):
            continue
        nt = m.node_tree
        for n in list(nt.nodes):
            if n.type != 'BSDF_PRINCIPLED' or n.inputs['Emission Strength'].is_linked:
                continue
            strength = n.inputs['Emission Strength'].default_value
            if strength == 0.0:
                continue
            geo = nt.nodes.new('ShaderNodeNewGeometry')
            mul = nt.nodes.new('ShaderNodeMath')
            mul.operation = 'MULTIPLY_ADD'  # backfacing * (-strength) + strength
            nt.links.new(geo.outputs['Backfacing'], mul.inputs[0])
            mul.inputs[1].default_value = -strength
            mul.inputs[2].default_value = strength
            nt.links.new(mul.outputs[0], n.inputs['Emission Strength'])
            print("one-sided emission", m.name, strength)
sc = bpy.context.scene
sc.render.engine = 'CYCLES'
sc.cycles.device = 'CPU'
sc.cycles.samples = spp
sc.cycles.seed = seed
sc.cycles.use_denoising = False
sc.cycles.use_adaptive_sampling = False
bounces = int(opts.get("bounces", 16))
sc.cycles.max_bounces = bounces
# Blender's defaults cap diffuse and glossy bounces at 4 (lodestar has no per-lobe caps).
sc.cycles.diffuse_bounces = bounces
sc.cycles.glossy_bounces = bounces
sc.cycles.transmission_bounces = bounces
sc.cycles.transparent_max_bounces = bounces
sc.cycles.volume_bounces = bounces
if "threshold" in opts:
    sc.cycles.light_sampling_threshold = float(opts["threshold"])
sc.cycles.sample_clamp_direct = 0.0
sc.cycles.sample_clamp_indirect = 0.0
sc.cycles.blur_glossy = 0.0
sc.cycles.caustics_reflective = True
sc.cycles.caustics_refractive = True
sc.render.threads_mode = 'FIXED'
sc.render.threads = 2
sc.render.resolution_x = res
sc.render.resolution_y = res
sc.render.resolution_percentage = 100
sc.cycles.pixel_filter_type = 'BOX'  # lodestar's pixel filter: the pixel's square
sc.cycles.filter_width = 1.0
sc.view_settings.view_transform = 'Standard'
w = bpy.data.worlds.new("w"); sc.world = w
w.use_nodes = True
bg = w.node_tree.nodes.get("Background")
bg.inputs[0].default_value = (world, world, world, 1.0)
bg.inputs[1].default_value = 1.0
cams = [o for o in sc.objects if o.type == 'CAMERA']
sc.camera = cams[0]
for o in sc.objects:
    if o.type == 'LIGHT':
        print("light", o.data.type, o.data.energy, getattr(o.data, 'angle', None))
        if o.data.type == 'SUN':
            o.data.angle = 0.0
sc.render.image_settings.file_format = 'OPEN_EXR'
sc.render.image_settings.color_depth = '32'
sc.render.filepath = out
import time
t0 = time.time()
bpy.ops.render.render(write_still=True)
print("render seconds %.1f" % (time.time() - t0))
