# Rank 4096 candidate grasps of the stand-in on the Table II cylinder:
#   jaxgrasp rank --config configs/rank.yaml
# Fields are the options of `jaxgrasp rank` (command-line options win).
command: rank
hand: kanazawa_standin
object: "cylinder:r=0.038,h=0.025"
fingers: [thumb, index, middle]
model: fpc
load: 1.0
cm_box: [0, 0, 0]
p_max_object: 0.003
p_max_finger: 0.003
n: 4096
seed: 0
sampler: categorical   # contact-set draws: the stream the committed results were sampled with
top: 10
solver: highs
chunk_size: 512
out: experiments/results/rank
