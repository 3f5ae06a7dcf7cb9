# kubectl apply -k docker/k8s        (or: kubectl kustomize docker/k8s)
# Set the image with `kustomize edit set image facesynth=REGISTRY/facesynth:TAG`,
# or edit `images` below; add `namespace: NAME` to deploy into a namespace.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: facesynth
    includeSelectors: false
resources:
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
images:
  - name: facesynth
    newName: facesynth
    newTag: "0.9.0"
