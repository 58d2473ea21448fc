"""Renders a glTF with Cycles (CPU, no denoising) through Blender's glTF importer.
usage: python cycles_render.py scene.gltf out.exr spp seed world_rgb(0 or 1) res [DISTRIBUTION]
DISTRIBUTION (optional) overrides the microfacet distribution of every Principled BSDF the
importer made: GGX (single scattering, as lodestar) or MULTI_GGX (Blender's default)."""
import bpy, sys
scene_path, out, spp, seed, world, res = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=scene_path)
if len(sys.argv) > 7:
    for m in bpy.data.materials:
        for n in (m.node_tree.nodes if m.node_tree else []):
            if n.type == 'BSDF_PRINCIPLED':
                n.distribution = sys.argv[7]
                print("distribution", m.name, n.distribution)
sc = bpy.context.scene
sc.render.engine = 'CYCLES'
sc.cycles.device = 'CPU'
sc.cycles.samples = spp
sc.cycles.seed = seed
sc.cycles.use_denoising = False
sc.cycles.use_adaptive_sampling = False
sc.cycles.max_bounces = 16
# Blender's defaults cap diffuse and glossy bounces at 4 (lodestar has no per-lobe caps).
sc.cycles.diffuse_bounces = 16
sc.cycles.glossy_bounces = 16
sc.cycles.transmission_bounces = 16
sc.cycles.transparent_max_bounces = 16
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
bpy.ops.render.render(write_still=True)
