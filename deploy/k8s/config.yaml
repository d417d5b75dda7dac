# The training config the scheduler and the learner read (workers get theirs from the
# scheduler). It builds on the images' own /etc/sacmrl/train.toml (configs/train.toml of the
# repository) and overrides what a cluster run changes; any key of configs/train.toml may be
# set here. Edit, `kubectl apply -k deploy/k8s`, then restart the scheduler and the learner.
apiVersion: v1
kind: ConfigMap
metadata:
  name: sacmrl-config
  labels:
    app.kubernetes.io/part-of: sacmrl
data:
  cluster.toml: |
    base = "/etc/sacmrl/train.toml"
    name = "sacmrl-k8s"

    [run]
    updates = 20000
    checkpoint_every_updates = 25
