# KubeRay RayJob: one large training run on Kubernetes (docs/OPERATIONS.md "A run on a cluster").
#
#   kubectl create secret generic sosmarl-redis --from-literal=password=...   # the external Redis's password
#   kubectl apply -f deploy/kuberay/rayjob.yaml
#   kubectl get rayjob sosmarl-large -w
#
# GCS fault tolerance: the head's GCS keeps its tables in the external Redis, so a restarted head pod picks up
# the cluster where it was (actors and the job's driver are recreated; the run resumes from its checkpoint via
# `sosmarl train --resume`). The same Redis, on a database number of its own (1), is the run store that
# `sosmarl runs` and `sosmarl dashboard` read.
#
# Token authentication (authOptions.mode: token): the operator makes a Secret with a random token and sets
# RAY_AUTH_MODE=token and RAY_AUTH_TOKEN in every Ray container, so the GCS, the raylets and the dashboard's job
# API refuse requests without it. The dashboard listens on the pod's address (0.0.0.0): the job's submitter pod
# reaches it through the head service, and the token guards it. Do not expose the head service outside the
# cluster; `kubectl port-forward svc/sosmarl-large-head-svc 8265` reaches it from your machine, and
# `kubectl get secret <cluster>-... -o jsonpath='{.data.auth_token}' | base64 -d` gives the token for
# `RAY_AUTH_MODE=token RAY_AUTH_TOKEN=... ray job ...` (deploy/README.md).
# Requires KubeRay >= 1.5.1 (authOptions; gcsFaultToleranceOptions since 1.3) and Ray >= 2.52.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: sosmarl-large
  labels:
    app: sosmarl
spec:
  entrypoint: >-
    python -m sosmarl train --config deploy/job-large.yaml --address auto
    --run-dir /shared/runs/large --run-store redis://sosmarl-redis:6379/1
    --set cluster.metrics_port=9100
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  backoffLimit: 0
  rayClusterSpec:
    rayVersion: "2.60.0"
    authOptions:
      mode: token   # every request to the GCS, raylets and dashboard (job API) needs the cluster's token
    gcsFaultToleranceOptions:
      redisAddress: "sosmarl-redis:6379"
      redisPassword:
        valueFrom:
          secretKeyRef:
            name: sosmarl-redis
            key: password
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"   # the submitter pod reaches the job API via the head service; the token guards it
        num-cpus: "0"   # the head runs the driver and the GCS only; actors go to the workers
      template:
        spec:
          containers:
            - name: ray-head
              image: sosmarl:0.1.0
              imagePullPolicy: IfNotPresent
              env:
                - name: SOSMARL_REDIS_PASSWORD   # the run store's password, never in the command line
                  valueFrom:
                    secretKeyRef:
                      name: sosmarl-redis
                      key: password
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 9100
                  name: sosmarl-metrics
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              volumeMounts:
                - name: shared
                  mountPath: /shared
          volumes:
            - name: shared   # checkpoints are written by the learner actor: every node mounts the run directory
              persistentVolumeClaim:
                claimName: sosmarl-runs
    workerGroupSpecs:
      - groupName: rollout
        replicas: 4
        minReplicas: 4
        maxReplicas: 4
        rayStartParams:
          resources: '"{\"rollout\": 1}"'   # the label placement.rollout / placement.probe ask for (job-large.yaml)
        template:
          spec:
            containers:
              - name: ray-worker
                image: sosmarl:0.1.0
                imagePullPolicy: IfNotPresent
                resources:
                  requests: {cpu: "16", memory: 32Gi}
                  limits: {cpu: "16", memory: 32Gi}
                volumeMounts:
                  - name: shared
                    mountPath: /shared
            volumes:
              - name: shared
                persistentVolumeClaim:
                  claimName: sosmarl-runs
      - groupName: learner
        replicas: 1
        minReplicas: 1
        maxReplicas: 1
        rayStartParams:
          num-gpus: "1"
          resources: '"{\"learner\": 1}"'   # the label placement.learner asks for (job-large.yaml)
        template:
          spec:
            containers:
              - name: ray-worker
                image: sosmarl:0.1.0-cuda
                imagePullPolicy: IfNotPresent
                resources:
                  requests: {cpu: "8", memory: 32Gi, nvidia.com/gpu: 1}
                  limits: {cpu: "8", memory: 32Gi, nvidia.com/gpu: 1}
                volumeMounts:
                  - name: shared
                    mountPath: /shared
            volumes:
              - name: shared
                persistentVolumeClaim:
                  claimName: sosmarl-runs
