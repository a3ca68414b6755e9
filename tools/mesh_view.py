#!/usr/bin/env python3
# Draws a reconstruction's mesh.ply as seen from one camera of its dataset, beside that
# camera's photo (flat-shaded, painter's order): a quick look at what the mesh holds.
# Usage: tools/mesh_view.py RUN_DIR IMAGE_NAME OUT.png [RECON_SUBDIR]  (RUN_DIR/posed/transforms.json,
# RUN_DIR/RECON_SUBDIR/mesh.ply and report.json; needs numpy and cv2)
import numpy as np, cv2, json, sys, os
run=sys.argv[1]; view=sys.argv[2]; out=sys.argv[3]
rd=sys.argv[4] if len(sys.argv)>4 else 'recon'; b=open(f'{run}/{rd}/mesh.ply','rb').read(); sc=json.load(open(f'{run}/{rd}/report.json')).get('nominal_scale') or 1.0
h=b.index(b'end_header\n')+11
hdr=b[:h].decode()
nv=int(hdr.split('element vertex ')[1].split()[0]); nf=int(hdr.split('element face ')[1].split()[0])
V=np.frombuffer(b[h:h+12*nv],dtype=np.float32).reshape(-1,3).astype(np.float64)
F=np.frombuffer(b[h+12*nv:h+12*nv+13*nf],dtype=np.uint8).reshape(-1,13)
idx=F[:,1:].copy().view(np.int32).reshape(-1,3)
j=json.load(open(f'{run}/posed/transforms.json'))
fr=[f for f in j['frames'] if os.path.basename(f['file_path'])==view][0]
M=np.array(fr['transform_matrix']); M=M@np.diag([1,-1,-1,1])  # GL -> CV
R=M[:3,:3]; t=M[:3,3]*sc
P=(V-t)@R  # camera coords
K=np.array([[j['fl_x'],0,j['cx']],[0,j['fl_y'],j['cy']],[0,0,1]])
img=np.zeros((j['h'],j['w'],3),np.uint8)
# shade triangles by normal facing, painter's algorithm far to near
n=np.cross(P[idx[:,1]]-P[idx[:,0]],P[idx[:,2]]-P[idx[:,0]]); n/=np.linalg.norm(n,axis=1,keepdims=True)+1e-12
z=P[idx].mean(axis=1)[:,2]
order=np.argsort(-z)
uv=(P@K.T); uv=uv[:,:2]/uv[:,2:3]
for f in order:
    if z[f]<=0: continue
    c=int(60+190*abs(n[f,2]))
    cv2.fillConvexPoly(img,uv[idx[f]].astype(np.int32),(c,c,c))
photo=cv2.imread(os.path.join(run,'posed',fr['file_path']))
cv2.imwrite(out,np.hstack([cv2.resize(photo,(320,240)),cv2.resize(img,(320,240))]))
print(nv,nf)
