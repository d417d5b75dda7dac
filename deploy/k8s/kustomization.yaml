# sacmrl on Kubernetes: `kubectl apply -k deploy/k8s` (see deploy/k8s/README.md).
# Images: build them from deploy/docker/sacmrl.Dockerfile (targets scheduler, learner,
# rollout-worker), push them to your registry, and point `images:` below at it.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: sacmrl
resources:
  - namespace.yaml
  - config.yaml
  - scheduler.yaml
  - learner.yaml
  - rollout-worker.yaml
images:
  - name: sacmrl-scheduler
    newTag: latest
  - name: sacmrl-learner
    newTag: latest
  - name: sacmrl-rollout-worker
    newTag: latest
