import sys; sys.path.insert(0, '.')
import numpy as np, torch, cv2
from omegaconf import OmegaConf
from hydra import compose, initialize_config_dir
from vmtorch.utils.config import to_container
torch.set_num_threads(1); cv2.setNumThreads(1)
with initialize_config_dir(config_dir=__import__('os').path.abspath('configs'), version_base=None):
    cfg = compose(config_name='evaluate', overrides=['suite=attention_loop'])
s = to_container(cfg.suite)
from vmtorch.control import CDSController
from vmtorch.experiments.attention_record import setup_world, start_trial
w = setup_world(s['record'], s['cds_ckpt'], CDSController, hide_distractors=False)
start_trial(w, 0, int(cfg.seed))
sc = w.scene
for name in ('target', 'obstacle', 'red_far', 'green_far', 'red_left'):
    try: print(name, np.round(sc.object_position(name), 3))
    except Exception as e: print(name, e)
ctl = w.ctl
print('track_blob_px', ctl.cfg.track_blob_px, 'target', ctl.cfg.target)
for side in ('left', 'right'):
    img = ctl.robot.render(side)
    seg = ctl.segmenter.segment(img, ctl.spec)
    print(side, 'biggest blob', seg.found, np.round(seg.uv, 1), seg.area_px)
est, uv_r = ctl.perceive()
print('est', est)
q_torso = ctl.robot.joints('torso') if ctl.cfg.torso_dofs else ctl.q_torso
print('torso', np.degrees(q_torso))
print('yaw', ctl.choose_yaw(est, q_torso))
c = sc.object_position('target')
print('yaw at the true glass', ctl.choose_yaw(np.asarray(c, float), q_torso))
w.close()
