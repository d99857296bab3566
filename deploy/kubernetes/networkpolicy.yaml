# Trainer pods run LLM-written reward code: they may talk to pods of this namespace (Ray's traffic
# with the head, the orchestrator and each other) and to the cluster DNS, and to nothing else. Takes
# effect where the network plugin enforces NetworkPolicy (Calico, Cilium, ...).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: d2c-trainers-egress
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/component: gpu-worker
  policyTypes: [Egress]
  egress:
    - to:
        - podSelector: {}
    - to:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: kube-system
          podSelector:
            matchLabels:
              k8s-app: kube-dns
      ports:
        - protocol: UDP
          port: 53
        - protocol: TCP
          port: 53
