import os, sys, time, numpy as np, cv2, torch
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', '..')))
from omegaconf import OmegaConf
from vmtorch.utils.config import to_container
from vmtorch.experiments.attention_eval import build_detectors, object_hits, _like
from vmtorch.experiments.attention_record import load_frames
from vmtorch.experiments import attention_eval as ae
from vmtorch.models.attention import load_attention
from vmtorch.models.projection import load_projection
from vmtorch.vision.attention_tracker import AttentionPipeline
torch.set_num_threads(1); cv2.setNumThreads(1)
import os
ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', '..', '..'))
S = to_container(OmegaConf.load(os.path.join(ROOT, 'configs/suite/attention.yaml')))
if os.environ.get('ATT_RUN9'):  # the run-9 SIFT settings these diagnostics started from (session 6 before the change)
    S['detectors']['keypoints'].update(region='mask', margin=0)
    S['attention'].update(pixel_fraction=0.3, budget_on='mask', budget_fill=False)
def setup(which='reach'):
    fr = load_frames(ROOT + '/' + (S['frames'] if which == 'reach' else S['random']['frames']))
    ref = load_frames(ROOT + '/' + S['frames'])
    hist, kp = build_detectors(ref, S['detectors'], 0)
    att = load_attention(ROOT + '/checkpoints/attention.pt'); proj = load_projection(ROOT + '/checkpoints/projection.pt')
    pipe = AttentionPipeline(att, proj, hist, kp, S['attention'], seed=0)
    pipe.measure_budget(ref['rgb'][0, 0])
    return fr, ref, hist, kp, att, proj, pipe
def peri_landscapes(pipe, q):
    qt = torch.as_tensor(np.asarray(q, float), dtype=torch.float32).reshape(1, -1)
    t = {'infer': 0.0, 'landscape': 0.0}
    return pipe._peripersonal(qt, 'keypoints', t)
