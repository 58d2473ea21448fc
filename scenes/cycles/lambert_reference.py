"""The exact image of normalmap_diffuse.gltf (Lambert, albedo 0.8, E = π W/m² from the
directional light, the bilinear-filtered normal map, 4×4 samples per pixel), averaged over the
same bands of normal-map tilt as compare.py's `normalmap` mode. Run in the scenes' directory."""
import numpy as np, math, zlib, struct
# decode domes.png (RGBA8, filter 0 rows as written by make_scenes.py)
data = open('domes.png','rb').read()
idat = b''; i = 8
while i < len(data):
    n = struct.unpack('>I', data[i:i+4])[0]; t = data[i+4:i+8]
    if t == b'IDAT': idat += data[i+8:i+8+n]
    i += 12 + n
raw = zlib.decompress(idat); N = 64
img = np.array([[list(raw[r*(1+4*N)+1+4*x: r*(1+4*N)+1+4*x+3]) for x in range(N)] for r in range(N)], float) / 255 * 2 - 1
a = math.radians(-40)
# node rotation about X by -40 deg applied to (0,0,-1)
d = np.array([0.0, math.sin(a) * 1.0, -math.cos(a)])  # R_x(a) (0,0,-1) = (0, sin a, -cos a)
l = -d
print("to-light", l)
def sample(u, v):  # bilinear, repeat
    x = u * N - 0.5; y = v * N - 0.5; x0 = math.floor(x); y0 = math.floor(y); fx = x - x0; fy = y - y0
    t = lambda xx, yy: img[yy % N, xx % N]
    return (t(x0,y0)*(1-fx)+t(x0+1,y0)*fx)*(1-fy)+(t(x0,y0+1)*(1-fx)+t(x0+1,y0+1)*fx)*fy
W = 64; half = 3.0 * math.tan(0.35); S = 4
bands = [(0,1),(1,30),(30,50),(50,65),(65,90)]
acc = {b: [] for b in bands}
for j in range(W):
    for i in range(W):
        vals = []
        for sj in range(S):
            for si in range(S):
                x = (2 * (i + (si+.5)/S) / W - 1) * half; y = (1 - 2 * (j + (sj+.5)/S) / W) * half
                u, v = (x + 1.5) / 3, (1.5 - y) / 3
                n = sample(u, v); n = n / np.linalg.norm(n)
                vals.append(0.8 * max(0.0, float(n @ l)))
        x = (2 * (i + .5) / W - 1) * half; y = (1 - 2 * (j + .5) / W) * half
        u, v = (x + 1.5) / 3, (1.5 - y) / 3
        cx = (u * 4) % 1 - 0.5; cy = (v * 4) % 1 - 0.5
        r = math.hypot(cx, cy) / 0.45
        tilt = math.degrees(math.asin(min(r, 0.985))) if r < 1 else 0.0
        for b in bands:
            if b[0] <= tilt < b[1]: acc[b].append(np.mean(vals))
for b in bands: print(b, len(acc[b]), round(float(np.mean(acc[b])), 4))
