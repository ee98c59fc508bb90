import sys, pickle; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from bands import match
from regions import feats
from vmtorch.vision.attention import threshold_by_budget
from vmtorch.experiments.attention_eval import reach_plans
T = time.thread_time
every = int(sys.argv[1])
fr, ref, hist, kp, att, proj, pipe = setup('reach')
like, roles = _like(fr, S), [str(r) for r in fr['roles']]
sift = kp.detector
plans_tr = pickle.load(open('/tmp/attention_plans_tr.pkl', 'rb'))
objects = [str(o) for o in fr['objects']]; ko = objects.index('obstacle')
reach = reach_plans(fr, S)
plans_c = [[r, fr['positions'][i, ko][None]] for i, r in enumerate(reach)]
variants = [('bbox', 0, 0), ('bbox', 0, 1), ('bbox', 8, 0), ('bbox', 8, 1), ('components', 0, 0), ('components', 8, 0), ('components', 8, 1), ('components', 16, 1)]
idx = list(range(0, len(fr['rgb']), every))
for name, plans in (('motor', plans_c), ('motor_tracked', plans_tr)):
    R = {v: {'t': [], 'a': [], 'hit': [0, 0, 0]} for v in variants + ['full']}
    vis = [0, 0, 0]
    for i in idx:
        r0 = pipe.run(fr['rgb'][i], fr['q_proj'][i], 'motor', 'keypoints', plans[i])
        for v in variants + ['full']:
            tt, ar, dets = 0.0, 0, []
            for j in range(2):
                gray = cv2.cvtColor(fr['rgb'][i, j], cv2.COLOR_RGB2GRAY)
                best = 1e9
                for _ in range(3):
                    t0 = T()
                    if v == 'full':
                        kps, d = sift.detectAndCompute(gray, None); pts = np.array([k.pt for k in kps]).reshape(-1, 2); a = 76800
                    else:
                        pts, d, a = feats(sift, gray, r0.masks[j], *v)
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
    print(name, 'frames', len(idx), 'full hits', F['hit'], 'vis', vis)
    for v in variants:
        r = R[v]
        print(f'  {v}: area {np.mean(r["a"])/76800:.2f} time {np.median(r["t"])/tf:.3f} ({tf/np.median(r["t"]):.2f}x sift) | T {r["hit"][0]/F["hit"][0]:.3f} O {r["hit"][1]/F["hit"][1]:.3f} FP {r["hit"][2]/vis[2]:.3f}')
