# A notable event (fault injected, node died, phase change) for the recording and report.
std_msgs/Header header
string source
string kind
string detail_json
