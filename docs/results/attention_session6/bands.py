import sys; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from vmtorch.vision.attention import threshold_by_budget
from vmtorch.vision.detectors import Detection
T = time.thread_time
def bands_regions(mask, K, g):
    H, W = mask.shape
    rows = np.flatnonzero(mask.any(1))
    ed = np.linspace(0, len(rows), K + 1).round().astype(int)
    out = []
    for b in range(K):
        rr = rows[ed[b]:ed[b+1]]
        if len(rr) == 0: continue
        a, z = rr[0], rr[-1] + 1
        cols = np.flatnonzero(mask[a:z].any(0))
        c0, c1 = cols[0], cols[-1] + 1
        out.append((a, z, c0, c1, max(0, a-g), min(H, z+g), max(0, c0-g), min(W, c1+g)))
    return out
def feats(sift, gray, mask, K, g, fill=False):
    pts, ds, area = [], [], 0
    m8 = mask.view(np.uint8)
    for (a, z, c0, c1, A, Z, C0, C1) in bands_regions(mask, K, g):
        mm = np.zeros((Z - A, C1 - C0), np.uint8)
        mm[a-A:z-A, c0-C0:c1-C0] = 255 if fill else m8[a:z, c0:c1] * 255
        kps, d = sift.detectAndCompute(np.ascontiguousarray(gray[A:Z, C0:C1]), mm)
        area += (Z - A) * (C1 - C0)
        if d is not None and len(kps):
            pts.append(np.array([k.pt for k in kps]) + [C0, A]); ds.append(d)
    if not pts: return np.zeros((0, 2)), None, area
    return np.concatenate(pts), np.concatenate(ds), area
def match(kp, pts, desc):
    out = {}
    for name, d in kp.dets.items():
        if desc is None or len(pts) < 2:
            out[name] = Detection(False, np.full(2, np.nan), 0., np.zeros((0, 2)), len(pts)); continue
        pairs = kp.matcher.knnMatch(desc, d.model, k=2)
        idx = [p[0].queryIdx for p in pairs if len(p) == 2 and p[0].distance < kp.ratio * p[1].distance]
        good = pts[idx].reshape(-1, 2)
        out[name] = Detection(len(idx) >= kp.min_matches, np.median(good, 0) if len(idx) else np.full(2, np.nan), len(idx), good, len(pts))
    return out
if __name__ == '__main__':
    which = sys.argv[1]; every = int(sys.argv[2])
    fracs = [float(x) for x in sys.argv[3].split(',')]
    Ks = [int(x) for x in sys.argv[4].split(',')]; gs = [int(x) for x in sys.argv[5].split(',')]
    fr, ref, hist, kp, att, proj, pipe = setup(which)
    like, roles = _like(fr, S), [str(r) for r in fr['roles']]
    sift = kp.detector
    idx = range(0, len(fr['rgb']), every)
    fills = [int(x) for x in sys.argv[6].split(',')] if len(sys.argv) > 6 else [0]
    cfgs = [('full', 0, 0, 0, 0)] + [('bands', f, K, g, fl) for f in fracs for K in Ks for g in gs for fl in fills]
    R = {c: {'t': [], 'area': [], 'hit': [0, 0, 0]} for c in cfgs}
    vis = [0, 0, 0]
    for i in idx:
        lams = peri_landscapes(pipe, fr['q_proj'][i])
        masks = {f: [threshold_by_budget(lams[j], int(f * 76800)).mask for j in range(2)] for f in fracs}
        tfr = {}
        for c in cfgs:
            tt, ar = 0.0, 0
            dets = []
            for j in range(2):
                gray = cv2.cvtColor(fr['rgb'][i, j], cv2.COLOR_RGB2GRAY)
                best = 1e9
                for _ in range(3):
                    t0 = T()
                    if c[0] == 'full':
                        kps, d = sift.detectAndCompute(gray, None); pts = np.array([k.pt for k in kps]).reshape(-1, 2); a = 76800
                    else:
                        pts, d, a = feats(sift, gray, masks[c[1]][j], c[2], c[3], bool(c[4]))
                    best = min(best, T() - t0)
                tt += best; ar += a
                dets.append(match(kp, pts, d))
            R[c]['t'].append(tt); R[c]['area'].append(ar / 2)
            for j in range(2):
                for k, role in enumerate(roles):
                    b = fr['boxes'][i, j, k]
                    if b[4] < 30: continue
                    key = ('target', 'obstacle').index(role) if role in ('target', 'obstacle') else 2
                    R[c]['hit'][key] += object_hits(dets[j][like[k]], b, 3, 4)
                    if c[0] == 'full': vis[key] += 1
    F = R[cfgs[0]]
    tf = np.median(F['t'])
    print(which, 'frames', len(idx), 'visible', vis, 'full hits', F['hit'], 'full %.2f ms' % (1e3 * tf))
    for c in cfgs[1:]:
        r = R[c]
        sp = tf / np.median(r['t'])
        print(f'f {c[1]:.2f} K {c[2]} g {c[3]:2d} fill {c[4]}: area {np.mean(r["area"])/76800:.2f} time {np.median(r["t"])/tf:.3f} of full (sift-only speed-up {sp:.2f}x) | T {r["hit"][0]/F["hit"][0]:.3f} O {r["hit"][1]/F["hit"][1]:.3f} FP {r["hit"][2]/max(1,vis[2]):.3f}')
