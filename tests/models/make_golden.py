#!/usr/bin/env python3
"""Golden files for tests/models: the two networks built independently in PyTorch.

    python3 tests/models/make_golden.py [--out tests/models/golden]

Needs Debian's python3-torch and python3-torchvision (not needed by the test suite: the
golden files are committed). For each network it writes, in our tensor-file format
(weights_format.md, implemented here from the document):

  <net>_weights.cnt  random weights under the C++ network's tensor names, with the
                     metadata that rebuilds the network (load_network reads it as is)
  <net>_golden.cnt   input, the loss weights r*, the eval-mode outputs (running
                     statistics), the train-mode outputs (batch statistics), the loss
                     L = sum_k sum(r_k * out_k), grad:<name> = dL/d(parameter) for every
                     parameter, grad:input = dL/dx, and after:<name> for the BatchNorm
                     running statistics after the train-mode forward.

Every reference value is computed in float64 from the float32 weights and inputs, so the
golden values carry no float32 rounding of their own; the C++ side runs in float32.

The KPN is built by a small interpreter of yolov3.cfg's section list ([convolutional],
[shortcut], [route], [upsample], [yolo]), generated below exactly as the cfg file lists
them, so the C++ network's explicit wiring is checked against the cfg's. CullNet is
torchvision's own Bottleneck, wired as torchvision's ResNet-50 (its state-dict names are
checked against torchvision.models.resnet50 at width 1).
"""
import argparse
import os
import struct
import zlib

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

# ------------------------------------------------------------------------------------
# Tensor-file writer (weights_format.md).


MAGIC = b"\x89CNT\r\n\x1a\n"
VERSION = 1
ALIGN = 64


def align(v):
    return (v + ALIGN - 1) // ALIGN * ALIGN


def write_tensor_file(path, metadata, tensors):
    """metadata: {str: str}; tensors: list of (name, float32 torch tensor), file order.

    Fixed 64-byte header (magic, version, flags, directory size, data offset, data
    size, metadata and tensor counts, reserved zeros, header CRC-32 over bytes [0, 60)
    and the directory), the directory (metadata in ascending key order, then one entry
    per tensor: name, dtype 0 = float32, rank, dims, absolute offset, byte count), the
    64-aligned tensor data, and a CRC-32 of every byte before the trailer."""
    u32 = lambda v: struct.pack("<I", v)
    u64 = lambda v: struct.pack("<Q", v)
    meta = b""
    for k in sorted(metadata):
        kb, vb = k.encode(), metadata[k].encode()
        meta += u32(len(kb)) + kb + u32(len(vb)) + vb
    blobs = [t.detach().to(torch.float32).contiguous().numpy().tobytes() for _, t in tensors]
    entries_size = sum(4 + len(n.encode()) + 4 + 4 + 8 * t.dim() + 16 for n, t in tensors)
    directory_size = len(meta) + entries_size
    data_offset = align(64 + directory_size)
    pos, entries, offsets = data_offset, b"", []
    for (name, t), blob in zip(tensors, blobs):
        assert 1 <= t.dim() <= 4, name
        off = align(pos)
        nb = name.encode()
        entries += u32(len(nb)) + nb + u32(0) + u32(t.dim())
        entries += b"".join(u64(d) for d in t.shape) + u64(off) + u64(len(blob))
        offsets.append(off)
        pos = off + len(blob)
    data_size = align(pos) - data_offset
    directory = meta + entries
    assert len(directory) == directory_size
    head = MAGIC + u32(VERSION) + u32(0) + u64(directory_size) + u64(data_offset)
    head += u64(data_size) + u32(len(metadata)) + u32(len(tensors)) + bytes(12)
    assert len(head) == 60
    head += u32(zlib.crc32(directory, zlib.crc32(head)))
    body = bytearray(head + directory)
    body += bytes(data_offset - len(body))
    for off, blob in zip(offsets, blobs):
        body += bytes(off - len(body)) + blob
    body += bytes(data_offset + data_size - len(body))
    body += u32(zlib.crc32(bytes(body)))
    with open(path, "wb") as f:
        f.write(body)


# ------------------------------------------------------------------------------------
# KPN: yolov3.cfg as a section list.


def yolov3_sections(outputs):
    """The 107 sections of yolov3.cfg after [net], with `outputs` filters in the three
    output convs (255 in the original: 3 anchors x (4 + 1 + 80))."""
    s = []

    def conv(filters, size, stride=1, bn=True):
        s.append(dict(type="conv", filters=filters, size=size, stride=stride, bn=bn))

    conv(32, 3)
    for filters, blocks in [(64, 1), (128, 2), (256, 8), (512, 8), (1024, 4)]:
        conv(filters, 3, 2)  # downsample
        for _ in range(blocks):
            conv(filters // 2, 1)
            conv(filters, 3)
            s.append(dict(type="shortcut", src=-3))
    # Three detection heads; the second and third start from a route + 1x1 + upsample.
    for scale, filters in enumerate([512, 256, 128]):
        if scale > 0:
            s.append(dict(type="route", layers=[-4]))
            conv(filters, 1)
            s.append(dict(type="upsample"))
            s.append(dict(type="route", layers=[-1, 61 if scale == 1 else 36]))
        for _ in range(3):
            conv(filters, 1)
            conv(2 * filters, 3)
        conv(outputs, 1, bn=False)
        s.append(dict(type="yolo"))
    assert len(s) == 107
    return s


def scaled(c, width):
    return max(1, int(round(c * width)))


class DarknetFromCfg(nn.Module):
    def __init__(self, sections, width, out_channels):
        super().__init__()
        self.sections = sections
        self.layers = nn.ModuleDict()
        channels = []  # output channels of every section
        c = 3
        for i, sec in enumerate(sections):
            t = sec["type"]
            if t == "conv":
                bn = sec["bn"]
                filters = scaled(sec["filters"], width) if bn else out_channels
                m = nn.Module()
                m.conv = nn.Conv2d(c, filters, sec["size"], sec["stride"], sec["size"] // 2,
                                   bias=not bn)
                if bn:
                    m.bn = nn.BatchNorm2d(filters)
                self.layers[str(i)] = m
                c = filters
            elif t == "route":
                idx = [j if j >= 0 else i + j for j in sec["layers"]]
                c = sum(channels[j] for j in idx)
            channels.append(c)

    def forward(self, x):
        outs, saved = [], []
        for i, sec in enumerate(self.sections):
            t = sec["type"]
            if t == "conv":
                m = self.layers[str(i)]
                x = m.conv(x)
                if hasattr(m, "bn"):
                    x = F.leaky_relu(m.bn(x), 0.1)
            elif t == "shortcut":
                x = x + saved[i + sec["src"]]
            elif t == "route":
                idx = [j if j >= 0 else i + j for j in sec["layers"]]
                x = torch.cat([saved[j] for j in idx], 1)
            elif t == "upsample":
                x = F.interpolate(x, scale_factor=2, mode="nearest")
            elif t == "yolo":
                outs.append(x)
            saved.append(x)
        return outs


def conv_flops(model, x):
    total = [0]

    def hook(mod, inp, out):
        total[0] += 2 * out.numel() * mod.in_channels * mod.kernel_size[0] * mod.kernel_size[1]

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        model(x)
    for h in hs:
        h.remove()
    return total[0]


# ------------------------------------------------------------------------------------
# CullNet: torchvision's Bottleneck with GroupNorm, wired as resnet50.


def groups_for(channels, cpg):
    g = max(1, round(channels / cpg))
    g = min(g, channels)
    while channels % g:
        g -= 1
    return g


class CullNetTorch(nn.Module):
    def __init__(self, width, in_channels, cpg):
        super().__init__()
        Bottleneck = torchvision.models.resnet.Bottleneck
        norm = lambda c: nn.GroupNorm(groups_for(c, cpg), c)
        p64 = scaled(64, width)
        self.conv1 = nn.Conv2d(in_channels, p64, 7, 2, 3, bias=False)
        self.gn1 = norm(p64)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        inplanes = p64
        for li, (planes, blocks) in enumerate([(64, 3), (128, 4), (256, 6), (512, 3)]):
            p = scaled(planes, width)
            stride = 1 if li == 0 else 2
            mods = []
            for b in range(blocks):
                s = stride if b == 0 else 1
                down = None
                if s != 1 or inplanes != 4 * p:
                    down = nn.Sequential(nn.Conv2d(inplanes, 4 * p, 1, s, bias=False), norm(4 * p))
                mods.append(Bottleneck(inplanes, p, s, down, norm_layer=norm))
                inplanes = 4 * p
            setattr(self, "layer%d" % (li + 1), nn.Sequential(*mods))
        self.fc = nn.Linear(inplanes, 1)

    def logits(self, x):
        x = self.maxpool(F.relu(self.gn1(self.conv1(x))))
        for li in range(1, 5):
            x = getattr(self, "layer%d" % li)(x)
        return self.fc(torch.flatten(F.adaptive_avg_pool2d(x, 1), 1))

    def forward(self, x):
        return [torch.sigmoid(self.logits(x))]


def cullnet_names(model):
    """state-dict name -> our name (bn -> gn, as in the C++ header)."""
    out = {}
    for k in model.state_dict():
        parts = k.split(".")
        parts = [("gn" + p[2:]) if p.startswith("bn") else p for p in parts]
        out[k] = ".".join(parts)
    return out


# ------------------------------------------------------------------------------------
# Golden runs.


def randomise_norms(model, gen):
    """gamma ~ U(0.5, 1.5), beta ~ U(-0.2, 0.2); BatchNorm running mean ~ U(-0.2, 0.2),
    var ~ U(0.5, 1.5), so that loading and the running-statistics update are checked."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.BatchNorm2d, nn.GroupNorm)):
                m.weight.copy_(torch.rand(m.weight.shape, generator=gen) + 0.5)
                m.bias.copy_((torch.rand(m.bias.shape, generator=gen) - 0.5) * 0.4)
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.copy_((torch.rand(m.running_mean.shape, generator=gen) - 0.5) * 0.4)
                m.running_var.copy_(torch.rand(m.running_var.shape, generator=gen) + 0.5)


def run_golden(model, names, x, gen, metadata, out_dir, tag):
    """names: state-dict name -> our name (parameters and running statistics)."""
    sd = model.state_dict()
    weights = [(names[k], sd[k]) for k in sd if k in names]
    write_tensor_file(os.path.join(out_dir, tag + "_weights.cnt"), metadata, weights)

    m64 = model.double()
    x64 = x.double()
    with torch.no_grad():
        m64.eval()
        eval_outs = m64(x64)
    m64.train()
    x64.requires_grad_(True)
    outs = m64(x64)
    rs = [torch.rand(o.shape, generator=gen) * 2 - 1 for o in outs]
    loss = sum((r.double() * o).sum() for r, o in zip(rs, outs))
    loss.backward()

    golden = [("input", x)]
    golden += [("r%d" % k, r) for k, r in enumerate(rs)]
    golden += [("eval:out%d" % k, o) for k, o in enumerate(eval_outs)]
    golden += [("train:out%d" % k, o.detach()) for k, o in enumerate(outs)]
    golden.append(("loss", loss.detach().reshape(1)))
    params = dict(m64.named_parameters())
    for k in sd:
        if k not in names:
            continue
        if k in params:
            golden.append(("grad:" + names[k], params[k].grad))
        else:
            golden.append(("after:" + names[k], m64.state_dict()[k]))
    golden.append(("grad:input", x64.grad))
    # No "arch": that marks a weights file (cullnet info would try to load it as one).
    golden_meta = {("network" if k == "arch" else k): v for k, v in metadata.items()}
    write_tensor_file(os.path.join(out_dir, tag + "_golden.cnt"), golden_meta, golden)
    print("%s: %d weight tensors, %d golden tensors, loss %.6f" %
          (tag, len(weights), len(golden), loss.item()))


def kpn_names(model):
    return {k: k for k in model.state_dict() if not k.endswith("num_batches_tracked")}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                  "golden"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1234)

    # Reference figures at width 1 (printed for the C++ tests' constants).
    for outputs in (255, 32):
        net = DarknetFromCfg(yolov3_sections(outputs), 1.0, outputs)
        print("KPN width 1, %d outputs: %.4f GFLOP at 416, %d parameters" %
              (outputs, conv_flops(net, torch.zeros(1, 3, 416, 416)) / 1e9,
               sum(p.numel() for p in net.parameters())))
    cn = CullNetTorch(1.0, 4, 32)
    fc = 2 * cn.fc.in_features * cn.fc.out_features
    print("CullNet width 1: %.4f GFLOP at 112 (conv + fc), %d parameters" %
          ((conv_flops(cn, torch.zeros(1, 4, 112, 112)) + fc) / 1e9,
           sum(p.numel() for p in cn.parameters())))
    # Our names are torchvision's resnet50 names with bn -> gn.
    tv = torchvision.models.resnet50()
    tv_names = {k: v.shape for k, v in tv.state_dict().items()
                if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))}
    cn3 = CullNetTorch(1.0, 3, 32)
    cn3_names = {cullnet_names(cn3)[k]: v.shape for k, v in cn3.state_dict().items()}
    tv_renamed = {cullnet_names(tv)[k]: s for k, s in tv_names.items()}
    assert set(cn3_names) == set(tv_renamed), set(cn3_names) ^ set(tv_renamed)
    for k, s in tv_renamed.items():
        assert k.startswith("fc.") or cn3_names[k] == s, k

    # KPN, width 1/16 at 64x64, batch 2, n = 9, c = 1: 20 output channels.
    kw, ks, n, c = 0.0625, 64, 9, 1
    kpn = DarknetFromCfg(yolov3_sections(2 * n + 1 + c), kw, 2 * n + 1 + c)
    for m in kpn.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, a=0.1)
    randomise_norms(kpn, gen)
    x = torch.rand(2, 3, ks, ks, generator=gen) * 2 - 1
    run_golden(kpn, kpn_names(kpn), x, gen,
               {"arch": "kpn-darknet53", "width": "0.0625", "input_size": str(ks),
                "keypoints": str(n), "classes": str(c)}, args.out, "kpn")

    # CullNet, width 1/16 at 48x48, batch 2, 2 channels per group.
    cw, cs, cpg = 0.0625, 48, 2
    net = CullNetTorch(cw, 4, cpg)
    randomise_norms(net, gen)
    x = torch.rand(2, 4, cs, cs, generator=gen) * 2 - 1
    run_golden(net, cullnet_names(net), x, gen,
               {"arch": "cullnet-resnet50-gn", "width": "0.0625", "input_size": str(cs),
                "in_channels": "4", "channels_per_group": str(cpg)}, args.out, "cullnet")


if __name__ == "__main__":
    main()
