import sys, pickle; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from bands import match
T = time.thread_time
every = int(sys.argv[1])
fr, ref, hist, kp, att, proj, pipe = setup('reach')
like, roles = _like(fr, S), [str(r) for r in fr['roles']]
sift = kp.detector
plans_tr = pickle.load(open('/tmp/attention_plans_tr.pkl', 'rb'))
budget = pipe.n_pixels
def grown(mask, e, g, H=240, W=320):
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    b = [rows[0] - e, rows[-1] + 1 + e, cols[0] - e, cols[-1] + 1 + e]
    core = (max(0, b[0]), min(H, b[1]), max(0, b[2]), min(W, b[3]))
    crop = (max(0, b[0] - g), min(H, b[1] + g), max(0, b[2] - g), min(W, b[3] + g))
    return core, crop
def adaptive(mask, g):
    e = 0
    while True:
        _, c = grown(mask, e + 1, g)
        if (c[1] - c[0]) * (c[3] - c[2]) > budget or e > 200: break
        e += 1
    return e
def feats(gray, mask, e, g):
    (r0, r1, c0, c1), (v0, v1, u0, u1) = grown(mask, e, g)
    mm = np.zeros((v1 - v0, u1 - u0), np.uint8); mm[r0 - v0:r1 - v0, c0 - u0:c1 - u0] = 255
    kps, d = sift.detectAndCompute(np.ascontiguousarray(gray[v0:v1, u0:u1]), mm)
    pts = np.array([k.pt for k in kps]).reshape(-1, 2) + [u0, v0]
    return pts, d, (v1 - v0) * (u1 - u0)
variants = [(0, 8), (10, 8), (20, 8), (30, 8), ('ad', 8), ('ad', 0)]
idx = list(range(0, len(fr['rgb']), every))
R = {v: {'t': [], 'a': [], 'hit': [0, 0, 0]} for v in variants + ['full']}
vis = [0, 0, 0]
for i in idx:
    r0 = pipe.run(fr['rgb'][i], fr['q_proj'][i], 'motor', 'keypoints', plans_tr[i])
    for v in variants + ['full']:
        tt, ar, dets = 0.0, 0, []
        for j in range(2):
            gray = cv2.cvtColor(fr['rgb'][i, j], cv2.COLOR_RGB2GRAY)
            e = (adaptive(r0.masks[j], v[1]) if v[0] == 'ad' else v[0]) if v != 'full' else 0
            best = 1e9
            for _ in range(3):
                t0 = T()
                if v == 'full':
                    kps, d = sift.detectAndCompute(gray, None); pts = np.array([k.pt for k in kps]).reshape(-1, 2); a = 76800
                else:
                    pts, d, a = feats(gray, r0.masks[j], e, v[1])
                best = min(best, T() - t0)
            tt += best; ar += a; dets.append(match(kp, pts, d))
        R[v]['t'].append(tt); R[v]['a'].append(ar / 2)
        for j in range(2):
            for k, role in enumerate(roles):
                b = fr['boxes'][i, j, k]
                if b[4] < 30: continue
                key = ('target', 'obstacle').index(role) if role in ('target', 'obstacle') else 2
                R[v]['hit'][key] += object_hits(dets[j][like[k]], b, 3, 4)
                if v == 'full': vis[key] += 1
F = R['full']; tf = np.median(F['t'])
print('motor_tracked frames', len(idx), 'full hits', F['hit'], 'vis', vis, 'budget', budget)
for v in variants:
    r = R[v]
    print(f'  grow {v}: area {np.mean(r["a"])/76800:.2f} time {np.median(r["t"])/tf:.3f} ({tf/np.median(r["t"]):.2f}x sift) | T {r["hit"][0]/F["hit"][0]:.3f} O {r["hit"][1]/F["hit"][1]:.3f} FP {r["hit"][2]/vis[2]:.3f}')
