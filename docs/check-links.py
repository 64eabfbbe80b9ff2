#!/usr/bin/env python3
"""Check every relative link and image in README.md and docs/*.md: the file exists,
and a #fragment matches a heading's GitHub anchor in the target markdown file.

    python3 docs/check-links.py [REPO_ROOT]     # exit 1 if any link is broken
"""
import glob, os, re, sys
root = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.chdir(root)
files = ['README.md'] + sorted(glob.glob('docs/*.md'))
def strip_code_blocks(t):
    return re.sub(r'^```.*?^```', '', t, flags=re.S | re.M)
def anchors(path):
    seen, out = {}, set()
    for line in strip_code_blocks(open(path).read()).split('\n'):
        m = re.match(r'^(#{1,6})\s+(.*?)\s*#*\s*$', line)
        if not m: continue
        t = re.sub(r'\[([^\]]*)\]\([^)]*\)', r'\1', m.group(2)).lower()
        t = re.sub(r'[^\w\- ]', '', t).replace(' ', '-')
        n = seen.get(t, 0); seen[t] = n + 1
        out.add(t if n == 0 else f'{t}-{n}')
    return out
bad = total = 0
for f in files:
    text = strip_code_blocks(open(f).read())
    text = re.sub(r'`[^`\n]*`', lambda m: '' if '](' not in m.group(0) else m.group(0), text)
    for m in re.finditer(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)', text):
        url = m.group(1)
        if re.match(r'^[a-z]+:', url): continue
        total += 1
        path, _, frag = url.partition('#')
        target = os.path.normpath(os.path.join(os.path.dirname(f), path)) if path else f
        if not os.path.exists(target):
            print(f'{f}: {url}: no such file {target}'); bad += 1; continue
        if frag:
            if os.path.isdir(target) or not target.endswith('.md'):
                print(f'{f}: {url}: fragment on a non-markdown target'); bad += 1; continue
            if frag not in anchors(target):
                print(f'{f}: {url}: no heading #{frag} in {target}'); bad += 1
print(f'{total} relative links checked in {len(files)} files, {bad} broken')
sys.exit(1 if bad else 0)
