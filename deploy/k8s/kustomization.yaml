# rebartie on a Kubernetes cluster:  kubectl apply -k deploy/k8s
# Images: build and push deploy/*/Dockerfile, then point the manifests at your registry
# (for example: kustomize edit set image rebartie/sequencer=registry.example/rebartie/sequencer:0.1.0).
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: rebartie
resources:
  - namespace.yaml
  - bus.yaml
  - zenohd.yaml
  - perception.yaml
  - pose-sampler.yaml
  - pose-sampler-hpa.yaml
  - pose-sampler-gpu.yaml
  - sequencer.yaml
