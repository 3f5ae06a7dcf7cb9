# facesynth: stateless, CPU-bound; the model bundle (~300 MB) is baked into the image
# at /models/default.facesynth and memory-mapped read-only. Nothing is written but /tmp.
#
# Bundle outside the image (optional): mount a read-only volume holding the file (a PVC
# with readOnly: true, or an OCI image volume on Kubernetes >= 1.31) at /bundle and set
# FACESYNTH_BUNDLE=/bundle/default.facesynth. Replace bundles by rolling out, never by
# rewriting a mapped file in place.
#
# API keys (optional): a Secret `facesynth-api-keys` whose key `api-keys` holds one key a
# line; add to the container
#   env:          - {name: FACESYNTH_API_KEYS_FILE, value: /etc/facesynth/api-keys}
#   volumeMounts: - {name: api-keys, mountPath: /etc/facesynth, readOnly: true}
# and to the pod
#   volumes:      - {name: api-keys, secret: {secretName: facesynth-api-keys}}
apiVersion: apps/v1
kind: Deployment
metadata:
  name: facesynth
  labels:
    app.kubernetes.io/name: facesynth
    app.kubernetes.io/component: api
spec:
  # The HPA (hpa.yaml) scales from here on; 3 = its minReplicas, so a client-side
  # `kubectl apply` of an unchanged manifest does not reset the HPA's count.
  replicas: 3
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: facesynth
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: facesynth
        app.kubernetes.io/component: api
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      # preStop (5 s) + the longest request (FACESYNTH_REQUEST_TIMEOUT_MS = 10 s) + margin
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: facesynth
      containers:
        - name: facesynth
          image: facesynth
          imagePullPolicy: IfNotPresent
          # the image's ENTRYPOINT is `facesynth serve`; settings come from the environment
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            - name: FACESYNTH_ADDR
              value: "0.0.0.0:8080"
            - name: FACESYNTH_BUNDLE
              value: /models/default.facesynth
            - name: FACESYNTH_LOG
              value: json
            # one CPU worker per core of the CPU limit (rounded up)
            - name: FACESYNTH_WORKERS
              valueFrom:
                resourceFieldRef:
                  containerName: facesynth
                  resource: limits.cpu
                  divisor: "1"
            # FACESYNTH_MAX_CONCURRENCY (requests admitted before 503 + Retry-After) is left
            # to the server's default, 8 × the cores it may use, which it reads from the
            # cgroup's CPU quota: 16 with limits.cpu 2, and it follows a changed limit.
            - name: FACESYNTH_REQUEST_TIMEOUT_MS
              value: "10000"
          resources:
            # Memory: the bundle is ~300 MB, memory-mapped read-only. Its page-cache pages
            # are charged to the memory cgroup of the container that faults them in, and
            # the service faults in every one at start (Bundle::open checks the CRC-32 of
            # every array), then keeps touching them on every request, so they stay in the
            # cgroup's active file LRU: they count in memory.current, in the kubelet's
            # working set (what eviction and `kubectl top` use) and against this limit.
            # Under the limit the kernel can drop clean bundle pages instead of OOM-killing,
            # but they are read back from disk at once (latency spikes), so the limit must
            # hold the whole bundle: ~270 MiB mapped + the heap (requests in flight, each
            # with a level-2 mesh and an 800×505 texture to encode: RssAnon 23 MiB at most
            # in docker/loadtest.sh, 28 MiB with 16 requests admitted) + a wide margin.
            # Pods on one node that map the same image file share the pages, but each page
            # is charged to whichever pod touched it first: per-pod figures differ, so size
            # from the sum (docker/loadtest.sh --mode compare shows RSS vs PSS).
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 768Mi
          startupProbe:
            # bundle open + model load: well under a second on a warm page cache; a cold
            # node reads ~300 MB first. Liveness and readiness wait for this (up to 60 s).
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 1
            timeoutSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
            successThreshold: 1
          livenessProbe:
            # /healthz must answer even when the service sheds load (503s) or its CPU
            # workers are busy, or overload would restart the pods
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              # keep serving while the endpoint removal reaches kube-proxy and the
              # ingress; SIGTERM (graceful: in-flight requests finish) comes after
              exec:
                command: ["/bin/sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        # on disk, not medium: Memory (tmpfs pages would count against the memory limit)
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
