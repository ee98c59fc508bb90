import sys; sys.path.insert(0, __import__('os').path.dirname(__import__('os').path.abspath(__file__)))
from common import *
from common import _like
from vmtorch.experiments.attention_eval import _tracker_trials
from vmtorch.vision.attention_tracker import AttentionTracker
import pickle
fr, ref, hist, kp, att, proj, pipe = setup('reach')
roles = [str(r) for r in fr['roles']]; like = _like(fr, S)
n = len(fr['rgb'])
tpipe = AttentionPipeline(att, proj, hist, None, S['attention'], seed=0)
plans_tr, m = _tracker_trials(fr, n, tpipe, AttentionTracker, S, roles, dict(S['tol_px']), 30.0, 'tracker')
print(m)
pickle.dump(plans_tr, open('/tmp/attention_plans_tr.pkl', 'wb'))
k = roles.index('obstacle')
rows = []
for i in range(n):
    r = pipe.run(fr['rgb'][i], fr['q_proj'][i], 'motor', 'keypoints', plans_tr[i])
    for j in range(2):
        b = fr['boxes'][i, j, k]
        if b[4] < 30: continue
        full = kp.detect(fr['rgb'][i, j])
        fh = object_hits(full['obstacle'], b, 3, 4); ah = object_hits(r.detections[j]['obstacle'], b, 3, 4)
        u0, v0, u1, v1 = (int(x) for x in b[:4])
        msk = r.masks[j]
        boxm = msk[v0:v1+1, u0:u1+1].mean() if msk is not None else -1
        fp = full['obstacle'].positives
        fin = fp[(fp[:,0]>=u0-3)&(fp[:,0]<=u1+3)&(fp[:,1]>=v0-3)&(fp[:,1]<=v1+3)]
        fin_m = int(sum(msk[int(round(y)), int(round(x))] for x, y in fin)) if msk is not None and len(fin) else 0
        has_plan = len(plans_tr[i]) > 1
        err = np.linalg.norm(plans_tr[i][1][0] - fr['positions'][i, k]) if has_plan else np.nan
        rows.append((i, j, fh, ah, boxm, len(fin), fin_m, has_plan, err, int(msk.sum()) if msk is not None else 0))
R = np.array(rows, float)
fh = R[:, 2] == 1; miss = fh & (R[:, 3] == 0)
print('visible', len(R), 'full hits', fh.sum(), 'attended', R[:, 3].sum(), 'misses among full hits', miss.sum())
print('misses without obstacle plan:', (miss & (R[:, 7] == 0)).sum())
mm = miss & (R[:, 7] == 1)
print('misses with plan: box-in-mask median %.2f, full matches in box median %.0f, of them in mask %.0f, plan error median %.3f m (hits: %.3f)' % (np.median(R[mm, 4]), np.median(R[mm, 5]), np.median(R[mm, 6]), np.nanmedian(R[mm, 8]), np.nanmedian(R[fh & (R[:,3]==1), 8])))
print('mask pixels median', np.median(R[:, 9]), 'budget', pipe.n_pixels)
print('box-in-mask of misses:', np.round(np.sort(R[mm, 4]), 2))
