apiVersion: v1
kind: Namespace
metadata:
  name: d2c
