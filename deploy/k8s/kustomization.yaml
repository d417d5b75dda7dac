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
  - networkpolicy.yaml
# TLS material and tokens as Secrets, from the files of
#   sacmrl secrets generate --out deploy/k8s/secrets
# (never committed: deploy/k8s/secrets/ is ignored by git). Servers get the certificate, its
# key and both tokens; workers only the CA and the worker token.
secretGenerator:
  - name: sacmrl-server-tls
    files:
      - secrets/ca.pem
      - secrets/server.pem
      - secrets/server.key
  - name: sacmrl-tokens
    files:
      - secrets/worker.token
      - secrets/admin.token
  - name: sacmrl-worker-credentials
    files:
      - secrets/ca.pem
      - secrets/worker.token
images:
  - name: sacmrl-scheduler
    newTag: latest
  - name: sacmrl-learner
    newTag: latest
  - name: sacmrl-rollout-worker
    newTag: latest
