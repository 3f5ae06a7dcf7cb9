apiVersion: v1
kind: Service
metadata:
  name: facesynth
  labels:
    app.kubernetes.io/name: facesynth
    app.kubernetes.io/component: api
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: facesynth
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
